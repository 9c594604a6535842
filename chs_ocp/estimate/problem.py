"""The floor parameters of a model fitted to a logged run: multiple-shooting least squares.

Unknowns: the model's full state at the shooting nodes (every ``stride``-th sample of the log;
velocities, slips and the other unmeasured states included) and the chosen floor keys
``theta``. With ``Phi`` the model's flow over one shooting interval under the logged commands
(RK4 steps or CVODES on the chain of the model file with ``theta`` free,
:class:`chs_ocp.physics.chain.ChainOptions` ``free_floor``), the problem is::

    min  1/2 sum_k |(y_k - h(x_k)) / sigma|^2  +  1/2 |(theta - theta_file) / sigma_prior|^2
    s.t. x_{k+1} = Phi(x_k, u_k, theta),   theta within its plausible range,

with ``y`` the measured poses (and pig angles and dolly positions, which are functions of the
poses: :func:`chs_ocp.physics.kinematics.link_geometry`). It is solved by IPOPT with the
Gauss-Newton Hessian of the cost (constrained Gauss-Newton), whose matrix at the solution
also gives the covariance of the estimate (:mod:`chs_ocp.estimate.report`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from chs_ocp.config.params import SPEED_MAX
from chs_ocp.estimate.collocation import CollocatedFlow
from chs_ocp.estimate.log import LogError, RunLog
from chs_ocp.estimate.options import EstimationOptions, key_range, prior_scale
from chs_ocp.physics import mbc
from chs_ocp.physics.kinematics import link_geometry
from chs_ocp.physics.model import Model
from chs_ocp.sim.integrators import spectral_radius
from chs_ocp.sim.interrupt import interruptible

__all__ = ["DataLayout", "EstimationProblem", "Fit", "build_problem", "dynamics_at",
           "initial_nodes", "log_data", "rk4_substeps", "solve", "state_bounds"]

_INTEGRATOR_TOL = 1e-8  # as the simulator's default (chs_ocp.sim.simulate)
_DAMPING = 1e-8  # Levenberg-Marquardt term of the Gauss-Newton matrix (scaled variables):
# states that the measurements see little of (a lateral filter that saturates) leave it
# nearly singular; the term shapes the steps only, not the solution (its gradient is exact)
_ACCEPTABLE = {"acceptable_iter": 5, "acceptable_tol": 1e-2, "acceptable_dual_inf_tol": 1e10,
               "acceptable_constr_viol_tol": 1e-9, "acceptable_obj_change_tol": 1e-10}
"""IPOPT's acceptable point: feasible to 1e-9 and the cost unchanged to 1e-10 (relative) over
five iterations. The Gauss-Newton steps converge linearly on a log with noise (the constraints'
curvature is left out), and the dual infeasibility reaches the tolerance after the estimate
has stopped moving."""
GAUSS_NEWTON_ITERATIONS = 40
"""Iterations of the Gauss-Newton solve before the exact Hessian takes over (:func:`solve`):
where it converges, it does in 10-40."""
RK4_RHO_H = 4.0
"""RK4 steps per log sample: ``RK4_RHO_H rho h`` (``rho h_step <= 1/4``): the flow's error on a
noise-free simulated log is then below 1e-5 of the parameters (1e-4 at ``rho h_step = 1/2``)."""
_DIFFERENCE_NOISE = math.sqrt(26.0) / 2.0  # noise of (-3 x0 + 4 x1 - x2) / 2 over that of x
_START_ACCELERATION = 1.0  # [m/s^2] about what a starting track gives an MBC
COLD_BOX = 2.0
"""Half-width of the box, in prior standard deviations, that the keys of a collocation
program started from the measured nodes are held in at first (:func:`solve`)."""
_TRACK_STILL = 0.05  # [m/s] a track commanded slower than this is taken as still (no slip)
_NO_START = 1e8  # [m/s] the start rows' deviations under an arrival cost: rows of no weight


@dataclass(frozen=True)
class DataLayout:
    """Sizes of the blocks of the program's data vector, in order: the measurements at the
    nodes ``y`` (m, M + 1), the commands ``u`` (2N, M stride), the sample lengths ``h``
    (stride, M) [s], the start rows' values ``start`` and standard deviations
    ``start_sigma`` (3N each), the prior's centre ``prior`` and weight ``prior_weight`` (p
    each, in the keys' prior scales: a weight of 1 is the prior of
    :func:`chs_ocp.estimate.options.prior_scale`), and with ``n_arrival`` the arrival cost
    of the first node and the keys together: its centre ``arrival`` (nx + p, the scaled
    variables) and the square root ``arrival_root`` (nx + p, nx + p) of its information
    (``R`` with ``R^T R`` the inverse covariance; the moving-horizon estimator's)."""

    n_y: int
    n_u: int
    n_h: int
    n_start: int
    n_theta: int
    n_arrival: int = 0

    def _sizes(self) -> dict[str, int]:
        return {"y": self.n_y, "u": self.n_u, "h": self.n_h, "start": self.n_start,
                "start_sigma": self.n_start, "prior": self.n_theta,
                "prior_weight": self.n_theta, "arrival": self.n_arrival,
                "arrival_root": self.n_arrival**2}

    @property
    def size(self) -> int:
        return sum(self._sizes().values())

    def slice(self, name: str) -> slice:
        """Where block ``name`` is."""
        offset = 0
        for key, n in self._sizes().items():
            if key == name:
                return slice(offset, offset + n)
            offset += n
        raise KeyError(name)

    def pack(self, **blocks: np.ndarray) -> np.ndarray:
        """The data vector of every block (arrays, column-major as CasADi reshapes)."""
        parts = []
        for key, n in self._sizes().items():
            part = np.asarray(blocks.get(key, np.zeros(0)), dtype=float).ravel(order="F")
            if part.size != n:
                raise ValueError(f"data block {key!r}: {part.size} values, {n} expected")
            parts.append(part)
        return np.concatenate(parts)


@dataclass(frozen=True)
class EstimationProblem:
    """The built program (:func:`build_problem`).

    Attributes
    ----------
    solver : casadi.Function
        IPOPT on the program with the Gauss-Newton Hessian, variables ``[z_0, ..., z_M,
        q]``: scaled node states ``x_k = scales * z_k`` and scaled parameters ``theta =
        prior * q``.
    exact_solver : callable
        Builds IPOPT on the program with its exact Hessian, started at the given point with
        the barrier at 1e-6 (the fallback of :func:`solve`; the moving-horizon estimator's
        solver from a shifted solution).
    residuals : casadi.Function
        ``r(w, data)``: the weighted residuals (measurements, the start rows, the arrival
        rows if any, then the prior rows).
    constraints : casadi.Function
        ``g(w, data)``: the scaled continuity gaps (and the collocation rows).
    layout : DataLayout
        Where the log's values are in ``data``.
    data : numpy.ndarray
        The program's parameters: the log's measurements at the nodes, commands, sample
        lengths, start rows and prior (:class:`DataLayout`); the moving-horizon estimator
        (:mod:`chs_ocp.estimate.horizon`) solves the same program with the data of every
        window.
    nodes : numpy.ndarray
        Indices of the log samples at the nodes, shape (M + 1,).
    x_scales : numpy.ndarray
        Scales of the state, shape (nx,).
    theta_scales : numpy.ndarray
        Scales of the parameters (their prior standard deviations), shape (p,).
    theta_file : numpy.ndarray
        The model file's values of the keys, shape (p,).
    bounds : numpy.ndarray
        Plausible range of every key, shape (p, 2).
    n_measurements : int
        Number of measurement residuals: the first rows of ``residuals``.
    n_start : int
        Then the rows of the start (3N, and 2N for a relaxed model): the first node's body
        velocities against those of the logged poses, and its lateral filters against its
        sliding velocities; then the arrival rows (``n_arrival``), then the prior rows, if
        any.
    channels : tuple of str
        Name of every measurement residual's channel (e.g. ``"X_1"``), in row order within
        one node.
    sigmas : numpy.ndarray
        The channels' noise standard deviations (m, rad), shape (m,).
    substeps : int
        RK4 steps per log sample (``integrator = "rk4"``; 0 with ``"collocation"``).
    interval : casadi.Function
        ``z_next = interval(z, U, H, q)``: one shooting interval in scaled variables, with the
        interval's commands ``U`` (2N, stride) and steps ``H`` (stride,) [s]; with
        ``"collocation"``, ``(z_next, rows) = interval(z, U, H, q, c)``
        (:class:`chs_ocp.estimate.collocation.CollocatedFlow`).
    commands : numpy.ndarray
        ``U`` of every interval side by side, shape (2N, M stride).
    steps : numpy.ndarray
        ``H`` of every interval as columns, shape (stride, M).
    method : str
        ``"rk4"``, ``"cvodes"`` or ``"collocation"`` (:meth:`EstimationOptions.method`).
    n_extra : int
        Variables of every interval besides its node (the collocation states and the chain's
        unknowns; 0 for the shooting integrators): ``w = [z_0 .. z_M, c_0 .. c_M-1, q]``.
    extra_bounds : numpy.ndarray
        Scaled bounds of one interval's variables, shape (n_extra, 2).
    propagate : callable
        ``(x_end, c) = propagate(x, U, H, theta)``: one interval from the state ``x`` [SI]
        at the keys ``theta``, with its variables ``c`` (a first guess).
    """

    solver: ca.Function
    exact_solver: Callable[[], ca.Function]
    residuals: ca.Function
    constraints: ca.Function
    layout: DataLayout
    data: np.ndarray
    nodes: np.ndarray
    x_scales: np.ndarray
    theta_scales: np.ndarray
    theta_file: np.ndarray
    bounds: np.ndarray
    n_measurements: int
    n_start: int
    n_arrival: int
    channels: tuple[str, ...]
    sigmas: np.ndarray
    substeps: int
    interval: ca.Function
    commands: np.ndarray
    steps: np.ndarray
    method: str
    n_extra: int
    extra_bounds: np.ndarray
    propagate: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                        tuple[np.ndarray, np.ndarray]]

    def running_tracks(self, model: Model, log: RunLog) -> np.ndarray:
        """Which tracks (2N,) run at the log's start: commanded faster than
        :data:`_TRACK_STILL`, the ground under them (from the measured poses) moving at
        least half as fast."""
        first = initial_nodes(model, log, self.nodes[:1])[0]
        return (np.abs(log.u[0]) > _TRACK_STILL) & (
            np.abs(_ground_speeds(model, first)) >= 0.5 * np.abs(log.u[0]))

    def first_guess(self, model: Model, log: RunLog,
                    steady: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Node states (M + 1, nx) to start from: :func:`initial_nodes`, with the extra
        states (slips, filters, bristles) of every node after the first carried over the
        interval before it on the model file's floor (their fixed point, which
        :func:`initial_nodes` assumes, is far off while the tracks start or stop); at the
        first node, no slip (tracks starting from rest: the slip builds up over the
        relaxation length) or, with ``steady``, the running tracks' slips
        (:meth:`running_tracks`) at their fixed point for the first command (a log that
        starts in motion, a window of a moving-horizon estimator). Also returns the
        intervals' variables (M, n_extra) of that propagation."""
        guess = initial_nodes(model, log, self.nodes)
        plant, stride = model.n_plant, self.steps.shape[0]
        first = guess[0, :plant].copy()
        ground = _ground_speeds(model, first)
        running = self.running_tracks(model, log) if steady else np.zeros(ground.size, bool)
        guess[0] = model.extend(first, np.where(running, log.u[0], ground))
        extras = np.zeros((guess.shape[0] - 1, self.n_extra))
        for k in range(1, guess.shape[0]):
            end, extras[k - 1] = self.propagate(
                guess[k - 1], self.commands[:, (k - 1) * stride : k * stride],
                self.steps[:, k - 1], self.theta_file)
            guess[k, plant:] = end[plant:]
        return guess, extras

    @property
    def n_variables(self) -> int:
        """Number of variables: nodes, the intervals' variables, the keys."""
        return self.nodes.size * self.nx + (self.nodes.size - 1) * self.n_extra + self.n_theta

    @property
    def nx(self) -> int:
        return int(self.x_scales.size)

    @property
    def n_theta(self) -> int:
        return int(self.theta_scales.size)

    def split(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Node states (M + 1, nx) and parameters (p,) of the variable vector ``w``."""
        w = np.asarray(w, dtype=float).ravel()
        z = w[: self.nodes.size * self.nx].reshape(-1, self.nx)
        return z * self.x_scales, w[-self.n_theta:] * self.theta_scales

    def pack(self, x: np.ndarray, theta: np.ndarray,
             extras: np.ndarray | None = None) -> np.ndarray:
        """The variable vector of node states (M + 1, nx), the intervals' variables
        (M, n_extra; default zeros) and parameters (p,)."""
        if extras is None:
            extras = np.zeros((self.nodes.size - 1) * self.n_extra)
        return np.concatenate([(np.asarray(x) / self.x_scales).ravel(),
                               np.asarray(extras, dtype=float).ravel(),
                               np.asarray(theta) / self.theta_scales])

    def variable_bounds(self, model: Model) -> np.ndarray:
        """Scaled bounds (n_w, 2) of the variables: :func:`state_bounds` at the nodes, the
        intervals' :attr:`extra_bounds`, the keys' plausible ranges."""
        n_int = self.nodes.size - 1
        return np.vstack([np.tile(state_bounds(model) / self.x_scales[:, None],
                                  (self.nodes.size, 1)),
                          np.tile(self.extra_bounds, (n_int, 1)),
                          self.bounds / self.theta_scales[:, None]])


@dataclass(frozen=True)
class Fit:
    """A solved estimation (:func:`solve`).

    Attributes
    ----------
    theta : numpy.ndarray
        Estimated values of the keys, shape (p,).
    x : numpy.ndarray
        Estimated states at the nodes, shape (M + 1, nx).
    w : numpy.ndarray
        The solution's variable vector.
    success : bool
        Whether IPOPT converged.
    status : str
        IPOPT's return status.
    iterations : int
        Iterations.
    wall_time_s : float
        Build and solve [s].
    cost : float
        ``1/2 |r|^2`` at the solution.
    hessian : str
        ``"gauss-newton"``, or ``"exact"`` if the Gauss-Newton solve did not converge and the
        exact Hessian finished it.
    """

    theta: np.ndarray
    x: np.ndarray
    w: np.ndarray
    success: bool
    status: str
    iterations: int
    wall_time_s: float
    cost: float
    hessian: str = "gauss-newton"


def _measurements(model: Model, log: RunLog, options: EstimationOptions):
    """The measurement function ``h(x)`` (SX), its weights and channel names, and the logged
    values ``y`` (K, m) they are compared with."""
    n, params = model.n_mbc, model.params
    x = ca.SX.sym("x", model.nx)
    rows, sigmas, names, columns = [], [], [], []
    deg = np.pi / 180.0
    for j in range(n):
        for k, s in enumerate(mbc.STATE_NAMES[:3]):
            rows.append(x[6 * j + k])
            sigmas.append(options.sigma_heading_deg * deg if k == 2 else options.sigma_position)
            names.append(f"{s}_{j + 1}")
            columns.append(log.poses[:, 3 * j + k])
    links = range(n - 1)
    geos = [link_geometry(x[6 * j : 6 * j + 3], x[6 * (j + 1) : 6 * (j + 1) + 3],
                          params.mbcs[j].rear_pin_offset, params.pig.length) for j in links]
    if options.pig_angles and log.pig_angles is not None:
        for j in links:
            rows.append(geos[j]["theta_P"])
            sigmas.append(options.sigma_pig_angle_deg * deg)
            names.append(f"theta_P_{j + 1}")
            columns.append(log.pig_angles[:, j])
    if options.dollies and log.dollies is not None:
        for j in links:
            rows.append(geos[j]["e_D"])
            sigmas.append(options.sigma_dolly)
            names.append(f"e_D_{j + 2}")
            columns.append(log.dollies[:, j])
    h = ca.Function("measurements", [x], [ca.vertcat(*rows)], ["x"], ["y"])
    return h, np.array(sigmas), tuple(names), np.column_stack(columns)


def _flow(model: Model, options: EstimationOptions, substeps: int, method: str) -> ca.Function:
    """``x+ = step(x, u, p)`` over one log sample: ``dx/ds = h f(x, u, theta)``, ``s in
    [0, 1]``, ``p = [h, theta]``; CVODES, or ``substeps`` RK4 steps (expanded to SX)."""
    free = model.with_options(free_floor=options.floor_keys)
    f = free.dynamics()
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    p = ca.SX.sym("p", 1 + len(options.keys))
    dae = {"x": x, "u": u, "p": p, "ode": p[0] * f(x, u, p[1:])}
    if method == "cvodes":
        return ca.integrator("log_step", "cvodes", dae, 0.0, 1.0,
                             {"reltol": _INTEGRATOR_TOL, "abstol": _INTEGRATOR_TOL,
                              "max_num_steps": 100_000, "disable_internal_warnings": True})
    rk = ca.integrator("log_step", "rk", dae, 0.0, 1.0,
                       {"number_of_finite_elements": substeps, "simplify": True})
    return rk.expand()


def _shooting_interval(step: ca.Function, stride: int, x_scales: np.ndarray,
                       theta_scales: np.ndarray) -> ca.Function:
    """``z_next = interval(z, U, H, q)``: ``stride`` steps of ``step`` (:func:`_flow`) in
    scaled variables (MX, so that CVODES is called, not inlined)."""
    nx, p = x_scales.size, theta_scales.size
    nu = step.size1_in("u")
    z_in, q_in = ca.MX.sym("z", nx), ca.MX.sym("q", p)
    u_in, h_in = ca.MX.sym("u", nu, stride), ca.MX.sym("h", stride)
    theta = q_in * theta_scales
    state = z_in * x_scales
    for i in range(stride):
        state = step(x0=state, u=u_in[:, i], p=ca.vertcat(h_in[i], theta))["xf"]
    return ca.Function("interval", [z_in, u_in, h_in, q_in], [state / x_scales])


def _start_velocities(model: Model, log: RunLog, first: np.ndarray,
                      options: EstimationOptions) -> tuple[np.ndarray, np.ndarray]:
    """The first node's body velocities from the logged poses (second-order one-sided
    differences, :func:`initial_nodes`) and their standard deviations: the noise of those
    differences, ``sqrt(26)/2`` times the position noise (or the heading noise times half a
    track tread) over the first sample interval, plus the change of velocity over one
    interval at :data:`_START_ACCELERATION` (the differences do not follow a track that
    starts or stops). The rows reuse the first three poses, already fitted: they count that
    information twice, a small overconfidence of the first node only."""
    h = float(log.t[1] - log.t[0])
    sigma_v = _DIFFERENCE_NOISE * options.sigma_position / h + _START_ACCELERATION * h
    rows, sigmas = [], []
    for j, params in enumerate(model.params.mbcs):
        rows += [6 * j + 3, 6 * j + 4, 6 * j + 5]
        sigma_w = _DIFFERENCE_NOISE * np.radians(options.sigma_heading_deg) / h
        sigmas += [sigma_v, sigma_v, max(sigma_w, sigma_v / (0.5 * params.tread))]
    return first[rows], np.array(sigmas)


def rk4_substeps(dynamics: ca.Function, x: np.ndarray, u: np.ndarray, h: float) -> int:
    """RK4 steps per log sample of ``h`` [s]: ``rho h / n <= 1 / RK4_RHO_H`` with ``rho`` the
    largest spectral radius of ``df/dx`` (:func:`chs_ocp.sim.integrators.spectral_radius`) at
    up to twelve of the states ``x`` (n, nx) with their commands ``u`` (n, nu): well inside
    RK4's stability region (2.8) and accurate on the fast slip and lateral modes."""
    picks = np.unique(np.linspace(0, len(x) - 1, min(len(x), 12)).astype(int))
    rho = np.nanmax([spectral_radius(dynamics, x[k], u[k]) for k in picks])
    if not np.isfinite(rho):
        return 8
    return max(1, math.ceil(RK4_RHO_H * rho * h))


def state_bounds(model: Model) -> np.ndarray:
    """Bounds (nx, 2) of the node states, in SI units: none on the poses; velocities within
    twice the fastest any input may ask for (:data:`SPEED_MAX`), the extra states within a
    hundred times their scale (a slip of 10, a filtered sliding velocity of 10 m/s). They
    keep the unmeasured states of the nodes out of the saturated regions of the smoothed
    friction laws, where the measurements see nothing of them."""
    tread = min(m.tread for m in model.params.mbcs)
    per_mbc = [np.inf] * 3 + [2 * SPEED_MAX, 2 * SPEED_MAX, 4 * SPEED_MAX / tread]
    extra = 100.0 * model.state_scales()[model.n_plant:]
    high = np.concatenate([np.tile(per_mbc, model.n_mbc), extra])
    return np.column_stack([-high, high])


def _ground_speeds(model: Model, x: np.ndarray) -> np.ndarray:
    """The ground speeds (2N,) [m/s] under the right and left tracks of every MBC of the
    plant state ``x`` (6N,): ``v_x +- omega B / 2``."""
    speeds = []
    for j, params in enumerate(model.params.mbcs):
        vx, omega = x[6 * j + 3], x[6 * j + 5]
        speeds += [vx + 0.5 * params.tread * omega, vx - 0.5 * params.tread * omega]
    return np.array(speeds)


def initial_nodes(model: Model, log: RunLog, nodes: np.ndarray) -> np.ndarray:
    """A first guess of the node states (M + 1, nx): the measured poses, body velocities from
    their central differences, and the relaxed model's extra states at their fixed point."""
    t, q = log.t, log.poses
    rates = np.gradient(q, t, axis=0, edge_order=2)
    guess = []
    for k in nodes:
        plant = []
        for j in range(model.n_mbc):
            theta = q[k, 3 * j + 2]
            c, s = np.cos(theta), np.sin(theta)
            xd, yd, wd = rates[k, 3 * j : 3 * j + 3]
            plant += [*q[k, 3 * j : 3 * j + 3], c * xd + s * yd, -s * xd + c * yd, wd]
        u = log.u[min(k, log.u.shape[0] - 1)]
        guess.append(model.extend(np.array(plant), u))
    return np.array(guess)


def dynamics_at(model: Model, options: EstimationOptions, theta: np.ndarray) -> ca.Function:
    """``xdot = f(x, u)`` of the model with the keys at ``theta`` (p,)."""
    free = model.with_options(free_floor=options.floor_keys).dynamics()
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    return ca.Function("dynamics", [x, u], [free(x, u, ca.DM(theta))], ["x", "u"], ["xdot"])


def _blocks(log: RunLog, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """The commands (2N, M stride) and sample lengths (stride, M) [s] of the ``M`` shooting
    intervals of ``stride`` samples of the log."""
    nodes = np.arange(0, log.t.size, stride)
    n_int = nodes.size - 1
    u_blocks = np.hstack([log.u[nodes[k] : nodes[k] + stride].T for k in range(n_int)])
    h_blocks = np.column_stack([np.diff(log.t[nodes[k] : nodes[k] + stride + 1])
                                for k in range(n_int)])
    return u_blocks, h_blocks


def log_data(layout: DataLayout, model: Model, log: RunLog, options: EstimationOptions,
             prior: np.ndarray, prior_weight: np.ndarray,
             arrival: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The program's data vector for ``log`` (:class:`DataLayout`): its measurements at the
    nodes, commands and sample lengths, the start rows of its first poses, and the prior's
    centre ``prior`` (p,) and weight ``prior_weight`` (p,) in the keys' prior scales; with
    ``arrival`` (centre (nx + p,) and information root (nx + p, nx + p) of the first node's
    scaled state and the scaled keys; a layout with ``n_arrival``), the arrival cost, and
    the start rows off (their deviations :data:`_NO_START`: the arrival cost holds the first
    node). A layout with ``n_arrival`` and no ``arrival``: no arrival cost (a zero root).

    Raises
    ------
    ValueError
        The log does not fit the layout (another number of samples or channels).
    """
    nodes = np.arange(0, log.t.size, options.stride)
    _, _, _, y = _measurements(model, log, options)
    u_blocks, h_blocks = _blocks(log, options.stride)
    first = initial_nodes(model, log, nodes[:1])[0]
    start, start_sigma = _start_velocities(model, log, first, options)
    n = layout.n_arrival
    centre, root = (np.zeros(n), np.zeros((n, n))) if arrival is None else arrival
    if arrival is not None:
        start_sigma = np.full(start_sigma.shape, _NO_START)
    return layout.pack(y=y[nodes].T, u=u_blocks, h=h_blocks, start=start,
                       start_sigma=start_sigma, prior=prior, prior_weight=prior_weight,
                       arrival=centre, arrival_root=root)


def build_problem(model: Model, log: RunLog, options: EstimationOptions,
                  theta: np.ndarray | None = None, arrival: bool = False) -> EstimationProblem:
    """Build the estimation program of ``options.keys`` for the ``log`` (module docstring).

    Parameters
    ----------
    model : Model
        The model of the model file (its floor gives the starting point and the prior).
    log : RunLog
        The log, with as many MBCs as the model.
    options : EstimationOptions
        Keys, noise levels, stride, prior.
    theta : numpy.ndarray, optional
        Values of the keys at which the RK4 steps are chosen (default: the file's).
    arrival : bool
        With the rows of an arrival cost on the first node and the keys, from the data
        (:class:`DataLayout`; the moving-horizon estimator's).

    Raises
    ------
    LogError
        The log's train is not the model's, or it is shorter than two shooting intervals.
    """
    if log.n_mbc != model.n_mbc:
        raise LogError(log.source, "", f"the log has {log.n_mbc} MBCs, the model "
                                       f"{model.params.source or model.params.name!r} "
                                       f"{model.n_mbc}")
    stride = options.stride
    nodes = np.arange(0, log.t.size, stride)
    if nodes.size < 3:
        raise LogError(log.source, "", f"--stride {stride}: the {log.t.size} samples fitted "
                                       f"give {nodes.size} shooting nodes; at least 3 are "
                                       "needed")
    guess = initial_nodes(model, log, nodes)
    theta_file = np.array([getattr(model.params.terrain, k) for k in options.floor_keys])
    nx, nu, p = model.nx, model.nu, len(options.keys)
    x_scales = model.state_scales()
    theta_scales = np.array([prior_scale(k) for k in options.keys])
    n_int = nodes.size - 1
    u_blocks, h_blocks = _blocks(log, stride)
    method = options.method(model.n_mbc)
    if method == "collocation":
        flow = CollocatedFlow(model, options.floor_keys, options.collocation_degree, stride,
                              x_scales, theta_scales)
        interval, n_extra, substeps = flow.interval, flow.n_extra, 0
        propagate, extra_bounds = flow.propagate, flow.bounds(
            state_bounds(model) / x_scales[:, None])
    else:
        substeps = rk4_substeps(
            dynamics_at(model, options, theta_file if theta is None else theta), guess,
            log.u[np.minimum(nodes, log.u.shape[0] - 1)], float(np.max(np.diff(log.t))))
        interval = _shooting_interval(_flow(model, options, substeps, method), stride,
                                      x_scales, theta_scales)
        n_extra, extra_bounds = 0, np.zeros((0, 2))

        def propagate(x, u, h, theta):
            z = interval(x / x_scales, u, h, theta / theta_scales)
            return np.asarray(z, dtype=float).ravel() * x_scales, np.zeros(0)

    h, sigmas, channels, _ = _measurements(model, log, options)
    layout = DataLayout(n_y=sigmas.size * (n_int + 1), n_u=nu * n_int * stride,
                        n_h=stride * n_int, n_start=3 * model.n_mbc, n_theta=p,
                        n_arrival=nx + p if arrival else 0)
    data = ca.MX.sym("data", layout.size)
    u_data, h_data = (ca.reshape(data[layout.slice(k)], *shape) for k, shape in
                      (("u", (nu, n_int * stride)), ("h", (stride, n_int))))
    n_z = (n_int + 1) * nx
    w = ca.MX.sym("w", n_z + n_int * n_extra + p)
    z = ca.reshape(w[:n_z], nx, n_int + 1)
    q = w[-p:]
    mapped = interval.map(n_int, "thread", 2)
    args = [z[:, :-1], u_data, h_data, ca.repmat(q, 1, n_int)]
    if n_extra:  # collocation: the interval's variables, and its collocation rows
        ends, rows = mapped(*args, ca.reshape(w[n_z : n_z + n_int * n_extra], n_extra, n_int))
        gaps = ca.vertcat(ca.vec(z[:, 1:] - ends), ca.vec(rows))
    else:
        gaps = ca.vec(z[:, 1:] - mapped(*args))

    # the residuals in SX (cheap: poses, and the pig angles / dollies they imply)
    ws, ds = ca.SX.sym("w", w.numel()), ca.SX.sym("data", layout.size)
    zs = ca.reshape(ws[:n_z], nx, n_int + 1)
    meas = h.map(n_int + 1)(zs * ca.DM(x_scales))
    y_data = ca.reshape(ds[layout.slice("y")], sigmas.size, n_int + 1)
    resid = [ca.vec((meas - y_data) / ca.DM(sigmas))]
    # the start: the first node's body velocities near those of the logged poses (without
    # it, the lateral compliance's fast oscillation lets a sideways start that dies out
    # between two samples explain a little of the log, a spurious optimum)
    velocity_rows = [6 * j + k for j in range(model.n_mbc) for k in (3, 4, 5)]
    first = zs[:, 0] * ca.DM(x_scales)
    start_data, start_scale = ds[layout.slice("start")], ds[layout.slice("start_sigma")]
    start_rows = [(first[velocity_rows] - start_data) / start_scale]
    if model.relaxed:  # and its lateral filters near its sliding velocities (time 0.05 s)
        n = model.n_mbc
        for j in range(n):
            filters = first[6 * n + 2 * (n + j) : 6 * n + 2 * (n + j) + 2]
            start_rows.append((filters - first[[6 * j + 4, 6 * j + 5]])
                              / start_scale[3 * j + 1 : 3 * j + 3])
    resid += start_rows
    n_arrival = layout.n_arrival
    if n_arrival:  # R ([z_0; q] - centre), R^T R the arrival's information
        root = ca.reshape(ds[layout.slice("arrival_root")], n_arrival, n_arrival)
        resid.append(ca.mtimes(root, ca.vertcat(ws[:nx], ws[-p:])
                               - ds[layout.slice("arrival")]))
    if options.prior:  # (q - centre) / (its standard deviation in prior scales)
        resid.append((ws[-p:] - ds[layout.slice("prior")]) * ds[layout.slice("prior_weight")])
    r = ca.vertcat(*resid)
    residuals = ca.Function("residuals", [ws, ds], [r], ["w", "data"], ["r"])
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", gaps.numel())
    jac = ca.jacobian(r, ws)
    hess = ca.Function("nlp_hess_l", [ws, ds, lam_f, lam_g],
                       [lam_f * ca.triu(ca.mtimes(jac.T, jac) + _DAMPING * ca.DM.eye(w.numel()))],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    nlp = {"x": w, "p": data, "f": 0.5 * ca.sumsqr(residuals(w, data)), "g": gaps}
    ipopt = {"print_level": 0, "sb": "yes", "tol": options.tol, "max_iter": options.max_iter,
             "mu_strategy": "adaptive", "nlp_scaling_method": "none", **_ACCEPTABLE}
    solver = ca.nlpsol("floor_estimate", "ipopt", nlp,
                       {"hess_lag": hess, "print_time": False,
                        "ipopt": {**ipopt, "max_iter": min(options.max_iter,
                                                           GAUSS_NEWTON_ITERATIONS)}})

    def exact() -> ca.Function:  # started from the Gauss-Newton point and multipliers
        return ca.nlpsol("floor_estimate_exact", "ipopt", nlp,
                         {"print_time": False,
                          "ipopt": {**ipopt, "warm_start_init_point": "yes",
                                    "mu_init": 1e-6}})

    bounds = np.array([key_range(k) for k in options.keys])
    values = log_data(layout, model, log, options, theta_file / theta_scales, np.ones(p))
    return EstimationProblem(
        solver=solver, exact_solver=exact, residuals=residuals,
        constraints=ca.Function("constraints", [w, data], [gaps], ["w", "data"], ["g"]),
        layout=layout, data=values,
        nodes=nodes, x_scales=x_scales, theta_scales=theta_scales, theta_file=theta_file,
        bounds=bounds, n_measurements=int(sigmas.size * nodes.size),
        n_start=sum(row.numel() for row in start_rows), n_arrival=n_arrival,
        channels=channels,
        sigmas=sigmas, substeps=substeps, interval=interval, commands=u_blocks,
        steps=h_blocks, method=method, n_extra=n_extra, extra_bounds=extra_bounds,
        propagate=propagate)


def solve(problem: EstimationProblem, model: Model, log: RunLog,
          theta0: np.ndarray | None = None, w0: np.ndarray | None = None,
          fallback: bool = True, solver: ca.Function | None = None) -> Fit:
    """Solve the program from the measured nodes (:func:`initial_nodes`) and ``theta0``
    (default: the model file's values), or from the variables ``w0``; with ``fallback``,
    an unconverged Gauss-Newton solve goes on with the exact Hessian. ``solver``: another
    solver of the program (default ``problem.solver``).

    From the measured nodes, a log whose tracks run at its start (:meth:`running_tracks`)
    is solved twice, its first node without slip and with the steady slips
    (:meth:`EstimationProblem.first_guess`), and the better optimum kept: the slips are not
    measured, and either start in the other's case can end in a spurious optimum at the
    keys' bounds (a window of a weaving MBC started without slip) or stop short of the
    optimum (a log trimmed to its moving part, whose slips are still building up, started
    steady).

    A collocation program started from the measured nodes is solved first with the keys
    within :data:`COLD_BOX` prior standard deviations of ``theta0``, then with their full
    bounds from there (if the keys stopped at the box): its collocation states, free
    between the samples, otherwise let the first iterations fall into a spurious optimum at
    the keys' bounds (a floor without friction on which the MBC coasts; seen on windows of a
    gentle NMPC turn, cost 110 against 49 at the optimum the box leads to).

    A stop signal (Ctrl-C, SIGTERM) inside IPOPT is a ``KeyboardInterrupt``.
    """
    tic = time.perf_counter()
    if w0 is None:  # cold: from each start the log's first node allows, the better optimum
        theta0 = problem.theta_file if theta0 is None else np.asarray(theta0, dtype=float)
        fits = []
        for steady in ([False, True] if problem.running_tracks(model, log).any() else [False]):
            nodes0, extras0 = problem.first_guess(model, log, steady)
            fits.append(_solve_from(problem, model, problem.pack(nodes0, theta0, extras0),
                                    fallback, solver, cold=True))
        best = min(fits, key=lambda f: (not f.success, f.cost))
        return replace(best, iterations=sum(f.iterations for f in fits),
                       wall_time_s=time.perf_counter() - tic)
    return _solve_from(problem, model, np.asarray(w0, dtype=float), fallback, solver,
                       cold=False, tic=tic)


def _solve_from(problem: EstimationProblem, model: Model, w0: np.ndarray, fallback: bool,
                solver: ca.Function | None, cold: bool, tic: float | None = None) -> Fit:
    """:func:`solve` from the variables ``w0``; ``cold``: from the measured nodes (the
    collocation's box, :data:`COLD_BOX`)."""
    tic = time.perf_counter() if tic is None else tic
    cold = cold and problem.method == "collocation"
    bounds = problem.variable_bounds(model)
    lbx, ubx = bounds[:, 0], bounds[:, 1]
    solver = problem.solver if solver is None else solver
    if cold:
        p, centre = problem.n_theta, w0[-problem.n_theta:]
        box_l, box_u = lbx.copy(), ubx.copy()
        box_l[-p:] = np.maximum(lbx[-p:], centre - COLD_BOX)
        box_u[-p:] = np.minimum(ubx[-p:], centre + COLD_BOX)
        sol, stats, iterations, hessian = _ipopt(problem, solver, w0, box_l, box_u, fallback)
        q = np.asarray(sol["x"], dtype=float).ravel()[-p:]
        edge = ((q <= box_l[-p:] + 1e-6) & (box_l[-p:] > lbx[-p:])) | (
            (q >= box_u[-p:] - 1e-6) & (box_u[-p:] < ubx[-p:]))
        if np.any(edge):  # released: the exact Hessian from the box's solution
            sol, stats, more, _ = _ipopt(problem, problem.exact_solver(), sol["x"], lbx, ubx,
                                         False, sol)
            iterations, hessian = iterations + more, "exact"
    else:
        sol, stats, iterations, hessian = _ipopt(problem, solver, w0, lbx, ubx, fallback)
    w = np.asarray(sol["x"], dtype=float).ravel()
    x, theta = problem.split(w)
    return Fit(theta=theta, x=x, w=w, success=bool(stats.get("success", False)),
               status=str(stats.get("return_status", "unknown")), iterations=iterations,
               wall_time_s=time.perf_counter() - tic, cost=float(sol["f"]), hessian=hessian)


def _ipopt(problem: EstimationProblem, solver: ca.Function, w0, lbx: np.ndarray,
           ubx: np.ndarray, fallback: bool, warm: dict | None = None):
    """``solver`` from ``w0`` within ``[lbx, ubx]`` (with the multipliers of the solution
    ``warm``, if given); with ``fallback``, an unconverged solve goes on with the exact
    Hessian. Returns the solution, the last solver's statistics, the iterations and the
    Hessian last used."""
    multipliers = {} if warm is None else {"lam_x0": warm["lam_x"], "lam_g0": warm["lam_g"]}
    with interruptible():
        sol = solver(x0=np.clip(np.asarray(w0, dtype=float).ravel(), lbx, ubx),
                     p=problem.data, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0, **multipliers)
    stats = solver.stats()
    iterations, hessian = int(stats.get("iter_count", 0)), "gauss-newton"
    if fallback and not stats.get("success", False):
        # The Gauss-Newton steps leave out the constraints' curvature; where the log starts
        # on the kink of a smoothed friction law they may cycle. The exact Hessian (with
        # IPOPT's inertia correction) goes on from where they stopped.
        solver, hessian = problem.exact_solver(), "exact"
        with interruptible():
            sol = solver(x0=sol["x"], p=problem.data, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0,
                         lam_x0=sol["lam_x"], lam_g0=sol["lam_g"])
        stats = solver.stats()
        iterations += int(stats.get("iter_count", 0))
    return sol, stats, iterations, hessian

