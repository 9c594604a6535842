"""Trajectory optimization of the train: the problem, stated apart from its transcription.

The problem is stated in continuous time on ``[0, T]``:

- state: the model state ``x`` (6N) augmented with the track speeds ``V_t`` (2N), so that the
  control is the track acceleration ``a = dV_t/dt`` (2N) and both the track-speed and the
  track-acceleration limits are simple bounds; ``u = V_t`` is the model input;
- dynamics ``dx/dt = f(x, V_t)`` (the model) and ``dV_t/dt = a``;
- objective ``w_T T + int (w_a |a|^2 + path terms) dt`` (:class:`Objective`);
- bounds ``|V_t| <= v_max``, ``|a| <= a_max``; hard dolly travel limits at every node;
- named path constraints ``lower <= g(x, V_t) <= upper`` at every node (e.g. clearance to the
  pillars) and named terminal constraints on ``x(T)`` (:class:`Constraint`);
- fixed or free final time.

:func:`solve` transcribes it with a strategy of :mod:`chs_ocp.ocp.transcription` and solves it with
IPOPT (default) or fatrop through ``casadi.Opti``; the result is a
:class:`chs_ocp.sim.results.Result`
of kind ``"ocp"`` with the solution on the grid, solver statistics and, when it fails, a report
of the violated constraints by name. :func:`replay` re-simulates a solution's track speeds and
measures how well the simulator reproduces it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from chs_ocp.config.params import GRAVITY
from chs_ocp.mine.clearance import exact_clearances
from chs_ocp.mine.layout import MineLayout
from chs_ocp.ocp.transcription import Dynamics, MultipleShooting, SemiExplicitDAE, Transcription
from chs_ocp.physics import mbc, smooth
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result
from chs_ocp.sim.simulate import simulate

#: Largest lateral offset of a pin in its dolly's frame, as a fraction of the pig length, at
#: every node (the loop closure has no solution at 1).
MAX_REACH = 0.99


@dataclass(frozen=True)
class TrackLimits:
    """Actuator limits of every track.

    Attributes
    ----------
    speed : float
        ``|V_t| <= speed`` [m/s].
    acceleration : float
        ``|dV_t/dt| <= acceleration`` [m/s^2].
    """

    speed: float = 1.0
    acceleration: float = 0.5

    def __post_init__(self) -> None:
        for name in ("speed", "acceleration"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"TrackLimits.{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class Constraint:
    """A named constraint ``lower <= g <= upper`` on the state (and track speeds).

    Attributes
    ----------
    name : str
        Name used in reports (e.g. ``"clearance"``, ``"final X_3"``).
    function : casadi.Function
        ``g = function(x, u)`` with ``x`` (6N) and ``u = V_t`` (2N); vector valued.
    lower, upper : float or array_like
        Bounds (``-inf``/``inf`` for one-sided).
    """

    name: str
    function: ca.Function
    lower: float | Sequence[float] = -math.inf
    upper: float | Sequence[float] = math.inf


@dataclass(frozen=True)
class Objective:
    """Weights of the objective ``w_T T + int w_a |a|^2 dt + sum of terms``.

    Attributes
    ----------
    time : float
        Weight of the final time [1/s] (only with a free final time).
    acceleration : float
        Weight of the squared track accelerations [s^3/m^2] (regularization).
    terms : tuple of (casadi.Function, numpy.ndarray or None)
        Extra integrands, integrated over time by the trapezoidal rule on the grid: ``l(x, u)``
        or, with data, ``l(x, u, p_k)`` where column ``k`` of the data array (shape
        ``(n_p, intervals + 1)``) is the parameter at node ``k`` (e.g. a reference point of a
        path-tracking problem).
    """

    time: float = 1.0
    acceleration: float = 1e-2
    terms: tuple[tuple[ca.Function, np.ndarray | None], ...] = ()


@dataclass(frozen=True)
class SolverOptions:
    """NLP solver options.

    Attributes
    ----------
    solver : {"ipopt", "fatrop"}
        NLP solver (both ship with CasADi's wheel).
    max_iter : int
        Iteration limit.
    tol : float
        Convergence tolerance.
    verbose : bool
        Print the solver's iteration log.
    expand : bool
        Expand the NLP into one SX graph before solving (fast evaluation of small models; for
        the train the graph and its Hessian take long to build).
    hessian : {"exact", "limited-memory"}
        IPOPT's Hessian of the Lagrangian: exact (CasADi's second derivatives) or a
        limited-memory quasi-Newton (L-BFGS) approximation, which on the train's turn needs
        fewer iterations (the exact Hessian is indefinite there and regularized in most of
        them) and no second derivatives to build or evaluate.
    raw : dict
        Escape hatch: solver-specific options passed on unchanged.
    """

    solver: Literal["ipopt", "fatrop"] = "ipopt"
    max_iter: int = 1000
    tol: float = 1e-6
    verbose: bool = False
    expand: bool = True
    hessian: Literal["exact", "limited-memory"] = "exact"
    raw: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.solver not in ("ipopt", "fatrop"):
            raise ValueError(f"solver must be 'ipopt' or 'fatrop', got {self.solver!r}")
        if self.hessian not in ("exact", "limited-memory"):
            raise ValueError(f"hessian must be 'exact' or 'limited-memory', "
                             f"got {self.hessian!r}")

    def plugin_options(self) -> tuple[dict, dict]:
        """``(casadi options, solver options)`` for ``Opti.solver``."""
        if self.solver == "ipopt":
            solver = {"max_iter": self.max_iter, "tol": self.tol,
                      "print_level": 5 if self.verbose else 0, "sb": "yes",
                      "mu_strategy": "adaptive", "hessian_approximation": self.hessian}
            plugin = {"expand": self.expand, "print_time": self.verbose}
        else:
            solver = {"max_iter": self.max_iter, "tol": self.tol,
                      "print_level": 10 if self.verbose else 0}
            plugin = {"expand": self.expand, "print_time": self.verbose,
                      "structure_detection": "auto", "debug": False}
        solver.update(self.raw)
        return plugin, solver


@dataclass(frozen=True)
class OCP:
    """A trajectory-optimization problem of the train, in continuous time.

    Attributes
    ----------
    model : Model
        The train.
    x0 : array_like, shape (6N,)
        Initial state.
    u0 : array_like, shape (2N,)
        Initial track speeds [m/s].
    limits : TrackLimits
        Track speed and acceleration limits.
    final_time : float or None
        Fixed final time [s], or None for a free final time (then ``time_bounds`` apply and
        ``objective.time`` weighs it).
    time_bounds : tuple of float
        ``(T_min, T_max)`` of a free final time [s].
    objective : Objective
        Objective weights and terms.
    path_constraints : tuple of Constraint
        Imposed at every node after the initial one (whose state is given).
    terminal : tuple of Constraint
        Imposed on the final state and track speeds.
    dolly_limits : bool
        Impose the hard dolly travel limits at every node.
    dolly_margin : float
        Distance every dolly keeps from its travel limits [m] (e.g. the end-zone width: an
        optimum that rides a dolly on a limit stops any re-simulation at the first error).
    """

    model: Model
    x0: np.ndarray
    u0: np.ndarray
    limits: TrackLimits = field(default_factory=TrackLimits)
    final_time: float | None = None
    time_bounds: tuple[float, float] = (1.0, 600.0)
    objective: Objective = field(default_factory=Objective)
    path_constraints: tuple[Constraint, ...] = ()
    terminal: tuple[Constraint, ...] = ()
    dolly_limits: bool = True
    dolly_margin: float = 0.0

    def __post_init__(self) -> None:
        nx, nu = self.model.nx, self.model.nu
        x0 = np.asarray(self.x0, dtype=float).ravel()
        u0 = np.asarray(self.u0, dtype=float).ravel()
        if x0.shape != (nx,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"OCP.x0 must be {nx} finite values, got shape {x0.shape}")
        if u0.shape != (nu,) or not np.all(np.isfinite(u0)):
            raise ValueError(f"OCP.u0 must be {nu} finite values, got shape {u0.shape}")
        if np.any(np.abs(u0) > self.limits.speed):
            raise ValueError(f"OCP.u0 exceeds the track speed limit {self.limits.speed} m/s")
        problem = self.model.check_state(x0)
        if problem:
            raise ValueError(f"OCP.x0 is not a valid state: {problem}")
        if self.final_time is not None and not self.final_time > 0:
            raise ValueError(f"OCP.final_time must be > 0 or None, got {self.final_time!r}")
        dolly = self.model.params.dolly
        if not 0.0 <= self.dolly_margin < 0.5 * (dolly.travel_max - dolly.travel_min):
            raise ValueError(f"OCP.dolly_margin must be in [0, half the dolly travel), got "
                             f"{self.dolly_margin!r}")
        lo, hi = self.time_bounds
        if not 0 < lo < hi:
            raise ValueError(f"OCP.time_bounds must satisfy 0 < T_min < T_max, got {lo, hi}")
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "u0", u0)

    def augmented_dynamics(self) -> ca.Function:
        """``zdot = F(z, a)`` with ``z = [x; V_t]`` and ``a = dV_t/dt`` (SX, named)."""
        f = self.model.dynamics()
        z = ca.SX.sym("z", self.model.nx + self.model.nu)
        a = ca.SX.sym("a", self.model.nu)
        x, vt = z[: self.model.nx], z[self.model.nx :]
        return ca.Function("ocp_dynamics", [z, a], [ca.vertcat(f(x, vt), a)],
                           ["z", "a"], ["zdot"])

    def augmented_dae(self) -> SemiExplicitDAE:
        """The augmented dynamics as the chain's free-body equations (semi-explicit DAE).

        The algebraic variables are the unknowns of the chain's linear system
        (:mod:`chs_ocp.physics.chain`: ``[nudot_1, lambda_1, nudot_2, ...]``, ``lambda_i = [F_PM_x,
        F_PM_y, F_DP_x, F_DP_y, N, T]``), scaled to order one: accelerations in m/s^2 and
        rad/s^2, forces in units of the MBC weight ``m g``, the dolly torque in ``m g x 1 m``.
        The residual is ``A(x, V_t, |N|) w - b(x, V_t, |N|)`` with the smooth ``|N|`` of the
        model, every row divided by its largest coefficient at the initial state. Its solution
        is the model's ``f`` (which takes a fixed number of Newton steps for ``|N|``: the same to
        its ``dolly_residual`` output).
        """
        model = self.model
        params, n = model.params, model.n_mbc
        fns = model.functions()
        scale = _unknown_scales(model)
        z = ca.SX.sym("z", model.nx + model.nu)
        a = ca.SX.sym("a", model.nu)
        w = ca.SX.sym("w", scale.size)
        x, vt = z[: model.nx], z[model.nx :]
        unknowns = w * scale
        normal = ca.vertcat(*[unknowns[9 * j + 7] for j in range(params.n_pig)])
        eps = 0.0 if model.options.exact else params.smoothing.force
        slope = smooth.abs_slope(normal, eps)
        lhs, rhs = fns.system(x, vt, slope, smooth.abs_(normal, eps) - slope * normal)
        zero = np.zeros(params.n_pig)
        rows = np.abs(np.array(fns.system(self.x0, self.u0, zero, zero)[0]) * scale).max(axis=1)
        residual = (ca.mtimes(lhs, unknowns) - rhs) / rows
        rates = []
        for j in range(n):
            rates += [*mbc.pose_rates(x[6 * j + 2], x[6 * j + 3 : 6 * j + 6]),
                      unknowns[9 * j : 9 * j + 3]]
        zdot = ca.vertcat(*rates, a)
        out = model.outputs()(x=x, u=vt)
        xdot = model.dynamics()(x, vt)
        parts = []
        for j in range(n):
            parts.append(xdot[6 * j + 3 : 6 * j + 6])
            if j < params.n_pig:
                pig, dolly = j + 1, j + 2
                parts += [out[f"{name}_{pig}"] for name in ("F_PM_x", "F_PM_y", "F_DP_x",
                                                             "F_DP_y")]
                parts.append(out[f"N_{dolly}"])
                if f"T_{dolly}" in out:
                    parts.append(out[f"T_{dolly}"])
        return SemiExplicitDAE(
            rhs=ca.Function("ocp_dae_rhs", [z, a, w], [zdot], ["z", "a", "w"], ["zdot"]),
            alg=ca.Function("ocp_dae_alg", [z, a, w], [residual], ["z", "a", "w"], ["res"]),
            guess=ca.Function("ocp_dae_guess", [z, a], [ca.vertcat(*parts) / scale],
                              ["z", "a"], ["w"]),
        )


def _unknown_scales(model: Model) -> np.ndarray:
    """Scales of the chain's unknowns (see :meth:`OCP.augmented_dae`)."""
    weight = model.params.mbcs[0].mass * GRAVITY
    per_link = [weight] * 5 + [weight * 1.0]  # [N] and the torque [N m]
    scales = []
    for j in range(model.n_mbc):
        scales += [1.0, 1.0, 1.0]
        if j < model.params.n_pig:
            scales += per_link if j < model.n_mbc - 1 else per_link[:5]  # the tail: no T
    return np.array(scales)


@dataclass(frozen=True)
class Guess:
    """Initial guess on the transcription grid.

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Times of the guess [s] (interpolated onto the grid).
    x : numpy.ndarray, shape (n, 6N)
        States.
    u : numpy.ndarray, shape (n, 2N)
        Track speeds.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray

    @classmethod
    def from_result(cls, result: Result) -> Guess:
        """Warm start from a simulation or a previous solution."""
        return cls(t=np.asarray(result.t), x=np.asarray(result.x),
                   u=np.asarray(result.u)[: len(result.t)])

    @property
    def duration(self) -> float:
        """Time span of the guess [s]."""
        return float(self.t[-1] - self.t[0])

    def on_grid(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States and track speeds at ``times`` from the guess's start (held beyond its end)."""
        query = self.t[0] + np.asarray(times, dtype=float)
        interp = [np.interp(query, self.t, col) for col in np.column_stack([self.x, self.u]).T]
        data = np.array(interp).T
        nx = self.x.shape[1]
        return data[:, :nx], data[:, nx:]


def solve(
    problem: OCP,
    method: Transcription | None = None,
    options: SolverOptions | None = None,
    guess: Guess | None = None,
) -> Result:
    """Transcribe and solve a trajectory-optimization problem.

    Parameters
    ----------
    problem : OCP
        The continuous-time problem.
    method : MultipleShooting or DirectCollocation, optional
        Transcription (default ``MultipleShooting()``).
    options : SolverOptions, optional
        NLP solver and its options (default IPOPT).
    guess : Guess, optional
        Warm start (e.g. ``Guess.from_result(simulation)``); default: the initial state held
        and, for a free final time, the middle of the time bounds.

    Returns
    -------
    Result
        Kind ``"ocp"``: ``t`` (n,), ``x`` (n, 6N) and ``u`` (n, 2N, track speeds) on the grid
        (n = intervals + 1), named outputs, ``cost``, ``success``, ``message`` (the solver's
        status and, on failure, the constraints that are violated at the last iterate),
        ``stats`` (iterations, solve time, status), ``metrics`` (``final_time_s``,
        ``constraint_violation``), and in ``outputs`` the track accelerations ``a_<input>``.
    """
    method = method or MultipleShooting()
    options = options or SolverOptions()
    model = problem.model
    nx, nu, n = model.nx, model.nu, method.intervals
    opti = ca.Opti()
    z = opti.variable(nx + nu, n + 1)
    acc = opti.variable(nu, n)
    free_time = problem.final_time is None
    if not free_time:
        t_guess = problem.final_time
    elif guess is None or guess.duration <= 0:
        t_guess = sum(problem.time_bounds) / 2
    else:
        t_guess = float(np.clip(guess.duration, *problem.time_bounds))
    ratio = opti.variable() if free_time else None  # T / t_guess: of order one (scaling)
    big_t = t_guess * ratio if free_time else problem.final_time
    h = big_t / n
    x, vt = z[:nx, :], z[nx:, :]

    grid = np.linspace(0.0, t_guess, n + 1)
    if guess is None:
        opti.set_initial(z, np.tile(np.r_[problem.x0, problem.u0], (n + 1, 1)).T)
    else:
        gx, gu = guess.on_grid(grid)
        opti.set_initial(z, np.column_stack([gx, gu]).T)
        opti.set_initial(acc, np.diff(gu, axis=0).T / (t_guess / n))
    if free_time:
        opti.set_initial(ratio, 1.0)
        opti.subject_to(opti.bounded(*problem.time_bounds, big_t))

    dynamics = Dynamics(problem.augmented_dynamics(),
                        problem.augmented_dae() if method.needs_dae else None)
    method.add_dynamics(opti, dynamics, z, acc, h)
    groups = _constraint_groups(problem, x, vt, acc)
    opti.subject_to(z[:, 0] == np.r_[problem.x0, problem.u0])
    for _, expr, lower, upper in groups:
        opti.subject_to(opti.bounded(lower, expr, upper))

    cost = problem.objective.time * big_t if free_time else 0.0
    effort = problem.objective.acceleration * ca.sumsqr(acc)  # exact: a is held
    trapezoid = np.r_[0.5, np.ones(n - 1), 0.5]
    for term, data in problem.objective.terms:
        args = [x, vt]
        if data is not None:
            if np.shape(data)[1:] != (n + 1,):
                raise ValueError(f"objective term {term.name()}: data has {np.shape(data)[1:]}"
                                 f" columns, the transcription has {n + 1} nodes")
            args.append(data)
        effort = effort + ca.dot(ca.sum1(term.map(n + 1)(*args)).T, trapezoid)
    opti.minimize(cost + h * effort)
    plugin, solver_opts = options.plugin_options()
    opti.solver(options.solver, plugin, solver_opts)

    start = time.perf_counter()
    error = ""
    try:
        sol = opti.solve()
        value, success = sol.value, True
    except RuntimeError as exc:  # solver failure: report it with the last iterate
        value, success, error = opti.debug.value, False, str(exc).strip().splitlines()[-1]
        try:
            value(z[0, 0])
        except RuntimeError:  # the solver did not start (e.g. fatrop's structure detection)
            initial = opti.initial()

            def value(expr, initial=initial):
                return opti.debug.value(expr, initial)
    elapsed = time.perf_counter() - start
    try:
        stats = opti.stats()
    except RuntimeError:  # the solver stopped before its first iterate
        stats = {"return_status": f"solver error: {error}"}
    return _result(problem, method, options, groups, value, success, stats, elapsed,
                   z, acc, big_t, cost + h * effort)


def _constraint_groups(problem: OCP, x, vt, acc) -> list[tuple[str, ca.MX, object, object]]:
    """Named groups ``(name, expression, lower, upper)`` of every inequality of the problem."""
    model, lim = problem.model, problem.limits
    n = acc.shape[1]
    groups = [
        ("track speed", vt[:, 1:], -lim.speed, lim.speed),
        ("track acceleration", acc, -lim.acceleration, lim.acceleration),
    ]
    if model.n_mbc + int(model.params.tail) > 1:
        rho, e_d = model.functions().reach.map(n)(x[:, 1:])
        groups.append(("pig reach", rho, -math.inf, MAX_REACH))
        if problem.dolly_limits:
            dolly = model.params.dolly
            groups.append(("dolly travel", e_d, dolly.travel_min + problem.dolly_margin,
                           dolly.travel_max - problem.dolly_margin))
    for con in problem.path_constraints:
        values = con.function.map(n)(x[:, 1:], vt[:, 1:])
        groups.append((con.name, values, _column(con.lower), _column(con.upper)))
    for con in problem.terminal:
        groups.append((con.name, con.function(x[:, -1], vt[:, -1]), _column(con.lower),
                       _column(con.upper)))
    return groups


def _column(bound):
    """Bound as a column (broadcast along the nodes by Opti)."""
    return np.asarray(bound, dtype=float).reshape(-1, 1) if np.ndim(bound) else float(bound)


def _violations(groups, value) -> dict[str, float]:
    """Largest violation of every constraint group at the given values."""
    out = {}
    for name, expr, lower, upper in groups:
        val = np.reshape(np.asarray(value(expr), dtype=float), expr.shape)
        val = np.where(np.isfinite(val), val, np.inf)  # a diverged iterate violates everything
        lo = np.broadcast_to(np.asarray(lower, dtype=float), val.shape) if np.ndim(lower) \
            else lower
        hi = np.broadcast_to(np.asarray(upper, dtype=float), val.shape) if np.ndim(upper) \
            else upper
        out[name] = float(np.max(np.maximum(np.maximum(lo - val, val - hi), 0.0), initial=0.0))
    return out


def _result(problem, method, options, groups, value, success, stats, elapsed, z, acc, big_t,
            objective) -> Result:
    """Package the solution (or the last iterate) as a Result."""
    model = problem.model
    nx, n = model.nx, method.intervals
    zv = np.atleast_2d(value(z))
    t_final = float(value(big_t)) if problem.final_time is None else problem.final_time
    t = np.linspace(0.0, t_final, n + 1)
    x, u = zv[:nx, :].T, zv[nx:, :].T
    out_fn = model.outputs().map(n + 1)
    outs = dict(zip(model.output_names, (np.array(v).ravel() for v in out_fn(x.T, u.T)),
                    strict=True))
    accel = np.atleast_2d(value(acc)).reshape(model.nu, n).T
    for j, name in enumerate(model.input_names):
        outs[f"a_{name}"] = np.r_[accel[:, j], accel[-1, j]]
    violations = _violations(groups, value)
    violated = {k: v for k, v in violations.items() if v > 1e-4}
    status = stats.get("return_status", "unknown")
    message = status if success else (
        f"{status}; violated constraints at the last iterate: "
        + (", ".join(f"{k} (by {v:.3g})" for k, v in sorted(violated.items(),
                                                            key=lambda kv: -kv[1]))
           or "none above 1e-4 (dynamics defects or no convergence)"))
    return Result(
        t=t, x=x, u=u, state_names=model.state_names, input_names=model.input_names,
        outputs=outs, success=success, message=message, cost=float(value(objective)),
        kind="ocp",
        stats={"solver": options.solver, "return_status": status,
               "iterations": int(stats.get("iter_count", -1)), "solve_time_s": elapsed,
               "transcription": type(method).__name__, "intervals": n},
        metrics={"final_time_s": t_final, "constraint_violation": violations},
        metadata={"model": model.params.to_dict(), "model_file": model.params.source},
    )


def replay(result: Result, model: Model, dt: float = 0.05,
           layout: MineLayout | None = None) -> tuple[Result, dict]:
    """Re-simulate an OCP solution's track speeds and compare with its trajectory.

    The track speeds of the solution are piecewise linear in time (the control is their
    piecewise-constant rate); the simulator holds them on steps of ``dt``, sampled at the step
    midpoints.

    Parameters
    ----------
    result : Result
        An OCP solution (:func:`solve`).
    model : Model
        The simulated model: the optimizer's (transcription error) or the nominal one, when
        the optimizer used a smoother model (modelling error as well).
    dt : float
        Simulation step [s].
    layout : MineLayout, optional
        Adds the exact clearance of the re-simulated train.

    Returns
    -------
    simulation : Result
        The re-simulation (CVODES).
    metrics : dict
        ``success``, ``message``, per MBC ``max_position_error_m`` (centre, over the solution
        grid) and ``final_position_error_m`` [m], ``max_heading_error_deg``, with pigs
        ``max_dolly_error_m``, and with a layout ``min_clearance_m`` [m].
    """
    t = np.asarray(result.t)
    steps = np.arange(0.0, t[-1] - 1e-9, dt) + 0.5 * dt
    speeds = np.column_stack([np.interp(steps, t, col) for col in np.asarray(result.u).T])
    sim = simulate(model, result.x[0], speeds, float(t[-1]), dt=dt)
    upto = t[t <= sim.t[-1] + 1e-9]
    states = np.column_stack([np.interp(upto, sim.t, col) for col in sim.x.T])
    ref = np.asarray(result.x)[: upto.size]
    pose = (states - ref).reshape(upto.size, model.n_mbc, 6)
    distance = np.hypot(pose[..., 0], pose[..., 1])
    metrics = {
        "success": bool(sim.success), "message": sim.message,
        "max_position_error_m": distance.max(axis=0).tolist(),
        "final_position_error_m": distance[-1].tolist(),
        "max_heading_error_deg": float(np.degrees(np.abs(pose[..., 2]).max())),
    }
    dollies = [name for name in sim.outputs if name.startswith("e_D_")]
    if dollies:
        metrics["max_dolly_error_m"] = float(max(
            np.max(np.abs(np.interp(upto, sim.t, sim.outputs[name])
                          - result.outputs[name][: upto.size])) for name in dollies))
    if layout is not None:
        metrics["min_clearance_m"] = float(np.min(exact_clearances(model, layout, sim.x)
                                                  ["min_clearance"]))
    return sim, metrics
