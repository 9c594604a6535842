"""The model between two log samples by Radau collocation of its free-body DAE, floor keys free.

``integrator = "collocation"`` of the floor estimation (:mod:`chs_ocp.estimate.problem`): on
every log sample (length ``h``, the logged command held) one Radau IIA element of ``degree``
points (:class:`chs_ocp.sim.collocation.Radau`) of the chain's free-body DAE
(:func:`chs_ocp.physics.free_body.free_body_dae`, the accelerations and constraint forces ``w``
as algebraic variables) with the floor keys ``theta`` as its last input::

    sum_r C[r, j] z_r = h rhs(x_j, u, w_j, theta) / s,   0 = alg(x_j, u, w_j, theta),

``x_j = s z_j`` the collocation states (scaled by :meth:`Model.state_scales`). Radau IIA is
L-stable, so that the fast lateral and slip modes of a 3-MBC train (about 86 1/s) need no step
limit: RK4 needs ``4 rho h`` = 34 steps per 0.1 s sample there, each through the sparse solve
of the chain's explicit ``f``, whose derivatives are about 15 times dearer than those of the
DAE. The collocation states and ``w`` of every sample are variables of the program
(:attr:`CollocatedFlow.n_extra` per shooting interval).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from chs_ocp.physics.free_body import free_body_dae, residual_rows, unknown_scales
from chs_ocp.physics.model import Model
from chs_ocp.sim.collocation import Radau

__all__ = ["CollocatedFlow"]

_GUESS_TOL = 1e-6  # CVODES tolerance of the first guess's propagation (a start, not the fit)


class CollocatedFlow:
    """One shooting interval of ``stride`` log samples by collocation (module docstring).

    Parameters
    ----------
    model : Model
        The model of the model file (its floor fixed: the residual's row scaling).
    floor_keys : tuple of str
        The free floor keys (without ``terrain.``).
    degree : int
        Radau points per sample.
    stride : int
        Log samples per shooting interval.
    x_scales, theta_scales : numpy.ndarray
        Scales of the state (nx,) and of the keys (p,).

    Attributes
    ----------
    n_extra : int
        Variables of one interval: ``stride * degree * (nx + nw)``.
    interval : casadi.Function
        ``(z_end, rows) = interval(z, U, H, q, c)``: the end state (scaled) and the
        collocation rows of one interval from the scaled node state ``z`` (nx,), commands
        ``U`` (2N, stride), sample lengths ``H`` (stride,) [s], scaled keys ``q`` (p,) and the
        interval's variables ``c`` (n_extra,).
    """

    def __init__(self, model: Model, floor_keys: tuple[str, ...], degree: int, stride: int,
                 x_scales: np.ndarray, theta_scales: np.ndarray) -> None:
        self.model, self.stride = model, int(stride)
        self.radau = Radau(int(degree))
        self.x_scales = np.asarray(x_scales, dtype=float)
        self.theta_scales = np.asarray(theta_scales, dtype=float)
        rows = residual_rows(model, model.initial_state(), np.zeros(model.nu))
        free = model.with_options(free_floor=floor_keys)
        self.dae = free_body_dae(free, rows)
        self.n_w = unknown_scales(model).size
        nx, nu, p, d = model.nx, model.nu, self.theta_scales.size, self.radau.degree
        self.n_point = nx + self.n_w
        self.n_extra = self.stride * d * self.n_point
        self.interval = self._build(nx, nu, p)
        x, u, th = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("theta", p)
        h = ca.SX.sym("h")
        ode = {"x": x, "u": u, "p": ca.vertcat(h, th), "ode": h * free.dynamics()(x, u, th)}
        self._flow = ca.integrator("guess_step", "cvodes", ode, 0.0, 1.0,
                                   {"reltol": _GUESS_TOL, "abstol": _GUESS_TOL,
                                    "max_num_steps": 100_000,
                                    "disable_internal_warnings": True})

    def _build(self, nx: int, nu: int, p: int) -> ca.Function:
        s, d = ca.DM(self.x_scales), self.radau.degree
        z, q = ca.SX.sym("z", nx), ca.SX.sym("q", p)
        u, h = ca.SX.sym("u", nu, self.stride), ca.SX.sym("h", self.stride)
        c = ca.SX.sym("c", self.n_extra)
        theta = q * ca.DM(self.theta_scales)
        start, rows = z, []
        for i in range(self.stride):
            block = c[i * d * self.n_point : (i + 1) * d * self.n_point]
            zc = [block[j * self.n_point : j * self.n_point + nx] for j in range(d)]
            wc = [block[j * self.n_point + nx : (j + 1) * self.n_point] for j in range(d)]
            rates = [self.dae.rhs(zj * s, u[:, i], wj, theta) / s
                     for zj, wj in zip(zc, wc, strict=True)]
            start, slopes = self.radau.equations(start, zc, rates, h[i])
            for slope, zj, wj in zip(slopes, zc, wc, strict=True):
                rows += [slope, self.dae.alg(zj * s, u[:, i], wj, theta)]
        return ca.Function("collocated_interval", [z, u, h, q, c], [start, ca.vertcat(*rows)],
                           ["z", "U", "H", "q", "c"], ["z_end", "rows"])

    def propagate(self, x: np.ndarray, u: np.ndarray, h: np.ndarray,
                  theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A first guess of one interval from the state ``x`` (nx,) [SI]: the model
        integrated (CVODES) over every sample with its command ``u[:, i]`` (2N, stride) and
        length ``h[i]`` [s] at the keys ``theta`` (p,) [their units].

        Returns
        -------
        x_end : numpy.ndarray
            The state at the interval's end (nx,) [SI].
        c : numpy.ndarray
            The interval's variables (n_extra,): collocation states on the line between the
            samples' states (scaled), the chain's unknowns there.
        """
        parts, state = [], np.asarray(x, dtype=float)
        for i in range(self.stride):
            end = np.asarray(self._flow(x0=state, u=u[:, i],
                                        p=np.concatenate([[h[i]], theta]))["xf"]).ravel()
            for xj in self.radau.interpolate(state, end):
                parts += [xj / self.x_scales,
                          np.asarray(self.dae.guess(xj, u[:, i], theta)).ravel()]
            state = end
        return state, np.concatenate(parts)

    def bounds(self, states: np.ndarray) -> np.ndarray:
        """Scaled bounds (n_extra, 2) of an interval's variables: the collocation states
        within ``states`` (nx, 2, scaled), the chain's unknowns free."""
        point = np.vstack([states, np.column_stack([np.full(self.n_w, -np.inf),
                                                    np.full(self.n_w, np.inf)])])
        return np.tile(point, (self.stride * self.radau.degree, 1))
