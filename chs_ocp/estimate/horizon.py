"""Moving-horizon estimation of the floor: the offline fit on a sliding window, beside the NMPC.

Every ``every`` control periods, the last ``window`` seconds of measured poses and applied
track speeds are fitted by the program of :mod:`chs_ocp.estimate.problem` (Radau collocation
of the chain's free-body DAE, or RK4 shooting; the floor keys free), built once for a window
of that many samples and solved again with the data of each new window (:func:`log_data`),
warm-started from the previous solution shifted by ``every`` samples.

The arrival cost is the posterior of the window that ended where the new one starts: a
Gaussian on the new window's first node (all of its state: poses, velocities, slips) and the
keys together, centred on that window's estimate of its last node and of the keys, with
their joint covariance from the Gauss-Newton KKT system
(:func:`chs_ocp.estimate.report.covariance`), the keys' part widened by the floor's drift
from that window's middle to the new one's (a random walk of ``drift`` prior scales per
square-root second)::

    P_arrival = P_then + diag(STATE_NOISE^2, drift^2 * window)

Both parts matter. A prior on the keys alone leaves every window's first node free: its
unmeasured velocities and slips then take up part of what the window says of the floor, and
a chain of 4 s windows of a weaving MBC stayed 1.6-3.3 standard deviations from the true
``mu_y`` where the fit of the whole run was within 1.6. And a posterior counts its samples
once: the posterior of the window just before the new one (which overlaps it) would count
the shared samples twice, an estimate overconfident and slow to move. With ``every`` below a
window's worth the windows form ``window / every`` interleaved chains, each with its own
posterior. The estimate follows a floor that changes slowly along the route and stays
within the declared plausible ranges (the variables' bounds). A window that no single floor
explains (residuals well above the declared noise, :data:`MISFIT`: the floor changed within
it) leaves the estimate as it was and restarts the arrival cost from the model file's prior.
Before the first full window the estimate is the model file's floor; a window whose solve
fails keeps the previous estimate (and says so in its record).

The first window is solved as the offline fit (Gauss-Newton, then the exact Hessian); the
later ones by IPOPT with the exact Hessian from the shifted solution (barrier at 1e-6):
Gauss-Newton steps, which leave out the curvature of the collocation rows, converge too
slowly from there (15 of them left 11 of 15 windows of a 3-MBC run unconverged or
infeasible), the exact ones in 8-25 iterations. In CasADi's virtual machine a 5 s window of
the 3-MBC train (25 samples, 3,500 variables) takes 2-4 s: the estimator runs beside the
simulated closed loop, not yet within its period.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from pydantic import field_validator

from chs_ocp.config.declare import ParameterError, choice, declared, integer, option, quantity
from chs_ocp.estimate.fit import channel_residuals
from chs_ocp.estimate.log import RunLog
from chs_ocp.estimate.options import DEFAULT_KEYS, EstimationOptions, parse_keys
from chs_ocp.estimate.problem import EstimationProblem, build_problem, log_data, solve
from chs_ocp.estimate.report import covariance, jacobians
from chs_ocp.physics.model import Model

__all__ = ["FEASIBLE", "MISFIT", "STATE_NOISE", "HorizonOptions", "HorizonRecord",
           "MovingHorizonEstimator"]

FEASIBLE = 1e-6
"""Largest scaled continuity gap or collocation row of a usable solve: an iterate of the
iteration limit that meets the model this well is taken (as the NMPC takes a feasible
iterate, :func:`chs_ocp.mpc.options.accepted`); its cost is near the optimum's after a
warm start."""

STATE_NOISE = 1e-3
"""Standard deviation added to every state of the arrival cost, in state scales (1 mm,
1 mm/s, 1 mrad/s, a slip of 1e-4): the fast states at a window's end (slips, lateral
filters, which forget their start in about 0.05 s) are functions of the slow ones and the
floor, so that the posterior covariance of the last node is singular; a small random walk
of the state between windows, like the floor's drift, keeps the arrival's information
finite."""

MISFIT = 1.5
"""Largest noise ratio (the window's weighted measurement residuals, RMS over their degrees
of freedom) of a window whose estimate is taken: with about 50 degrees of freedom a window
that the model explains stays below 1.3 in 999 of 1000 (chi-square). Above it no single floor
explains the window - the floor changed within it (or the noise is larger than declared): the
estimate is kept and the next arrival cost is the model file's prior again, so that the first
window past the change is fitted afresh."""


@declared
class HorizonOptions:
    """The moving-horizon estimator (``[mpc.estimation]`` of a scenario).

    Attributes
    ----------
    keys : tuple of str
        Floor keys estimated (``terrain.<key>``).
    window : float
        Length of the window [s] (at least 3 control periods).
    every : int or None
        Control periods between two solves; default a window's worth (windows that meet end
        to start: one chain of posteriors). A smaller value, which must divide the window's
        periods, solves overlapping windows, whose arrival costs come from the window that
        ended where each starts: ``window / every`` interleaved chains, each without a
        sample counted twice, whose estimates alternate.
    drift : float
        Random walk of the floor between windows, in prior scales (a quarter of each key's
        usual range) per square-root second.
    sigma_position : float
        Noise of the measured positions [m].
    sigma_heading_deg : float
        Noise of the measured headings [deg].
    integrator : {"collocation", "rk4"}
        How a window's model is carried between samples (:class:`EstimationOptions`):
        Radau collocation (a warm-started 4 s window of one MBC in about 0.06 s, of the
        3-MBC train 2-4 s), or RK4 shooting (one MBC: about 1.5 s; a train needs tens of
        steps per sample). Their estimates agree (weaving MBC: within 0.01 of ``mu_y``).
    collocation_degree : int
        Radau points per control period.
    max_iter : int
        Iteration limit of a solve.
    guard : bool
        Whether the NMPC's steering guard checks each estimate and stops the train before a
        turn the estimated floor cannot hold (:mod:`chs_ocp.mpc.guard`).
    adapt : bool
        Whether the kinematic NMPC's coefficients are identified again at each estimate and
        predicted with from the next period on (program parameters: nothing is rebuilt).
    """

    keys: tuple[str, ...] = option("floor keys estimated online", default=DEFAULT_KEYS)
    window: float = quantity("s", "length of the estimation window", default=6.0, gt=0.0,
                             le=600.0, usual=(2.0, 60.0))
    every: int | None = integer("control periods between two solves (default: a window's "
                                "worth, one chain of posteriors)", default=None, ge=1,
                                le=10_000)
    drift: float = quantity("1/sqrt(s)", "random walk of the floor, prior scales per "
                                         "square-root second", default=0.05, ge=0.0, le=10.0,
                            usual=(0.0, 1.0))
    sigma_position: float = quantity("m", "noise of the measured positions", default=0.01,
                                     gt=0.0, le=10.0, usual=(1e-4, 0.5))
    sigma_heading_deg: float = quantity("deg", "noise of the measured headings", default=0.1,
                                        gt=0.0, le=45.0, usual=(1e-3, 5.0))
    integrator: Literal["collocation", "rk4"] = choice(
        "integration of a window's model: Radau collocation or rk4 shooting",
        default="collocation")
    collocation_degree: int = integer("Radau points per control period", default=3, ge=1,
                                      le=5)
    max_iter: int = integer("iteration limit of a solve", default=100, ge=1, le=1000)
    guard: bool = option("stop the train before a turn the estimated floor cannot hold",
                         default=True)
    adapt: bool = option("predict with the kinematics identified at each estimate",
                         default=True)

    @field_validator("keys", mode="before")
    @classmethod
    def _keys(cls, keys):
        return parse_keys(keys)

    def fit_options(self) -> EstimationOptions:
        """The window's :class:`EstimationOptions`: the integrator, the prior on (the first
        arrival cost), every sample a node, no standstill skipped (the window slides)."""
        return EstimationOptions(keys=self.keys, sigma_position=self.sigma_position,
                                 sigma_heading_deg=self.sigma_heading_deg,
                                 pig_angles=False, dollies=False, stride=1, skip_rest=False,
                                 prior=True, integrator=self.integrator,
                                 collocation_degree=self.collocation_degree,
                                 max_iter=self.max_iter)


@dataclass(frozen=True)
class HorizonRecord:
    """One solve of the estimator.

    Attributes
    ----------
    t : float
        Time of the window's last sample [s].
    theta : numpy.ndarray
        The estimate after the solve (the previous one if it failed), shape (p,).
    std : numpy.ndarray
        Its standard deviations (the arrival cost's next centre and width), shape (p,).
    success : bool
        Whether the solve gave the estimate: converged, or a feasible iterate
        (:data:`FEASIBLE`) of the iteration limit, with a finite covariance, on a window
        that one floor explains (:data:`MISFIT`).
    status : str
        IPOPT's return status.
    iterations : int
        Iterations.
    solve_time_s : float
        Wall time of the solve and of the covariance [s].
    noise_ratio : float
        The window's residuals against the declared noise (about 1 if the model with one
        floor explains the window).
    """

    t: float
    theta: np.ndarray
    std: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    noise_ratio: float


class MovingHorizonEstimator:
    """The floor estimated on a sliding window of the measured run (module docstring).

    Parameters
    ----------
    model : Model
        The controller's model (its floor: the estimate before the first window, and the
        first arrival cost's centre).
    options : HorizonOptions
    period : float
        Control period [s]: the samples of the window.
    """

    def __init__(self, model: Model, options: HorizonOptions, period: float) -> None:
        self.model, self.options, self.period = model, options, float(period)
        self.fit_options = options.fit_options()
        self.samples = max(3, round(options.window / self.period)) + 1  # nodes in a window
        if options.every is not None and (self.samples - 1) % options.every:
            raise ParameterError("HorizonOptions", "every", f"{options.every} control "
                                 f"periods do not divide the window's {self.samples - 1} "
                                 f"({options.window:g} s at {self.period:g} s): a window "
                                 "would start where none ended (no arrival cost)")
        self.problem: EstimationProblem | None = None  # built at the first full window
        self._jacobians = None
        keys = self.fit_options.floor_keys
        self.file_values = np.array([getattr(model.params.terrain, k) for k in keys])
        self.reset()

    def reset(self) -> None:
        """Forget every sample and estimate (a new run; the program is kept)."""
        self._t: deque[float] = deque(maxlen=self.samples)
        self._poses: deque[np.ndarray] = deque(maxlen=self.samples)
        self._u: deque[np.ndarray] = deque(maxlen=self.samples)
        self._count = self._w_count = 0
        self._w: np.ndarray | None = None
        self.theta = self.file_values.copy()
        self.std = np.full(self.file_values.size, np.nan)
        self.records: list[HorizonRecord] = []
        self._posteriors: dict[int, tuple[np.ndarray, np.ndarray] | None] = {}

    @property
    def every(self) -> int:
        """Control periods between two solves (``options.every`` resolved)."""
        return self.options.every or self.samples - 1

    @property
    def keys(self) -> tuple[str, ...]:
        """The keys estimated (``terrain.<key>``)."""
        return self.fit_options.keys

    def update(self, t: float, x: np.ndarray, u: np.ndarray) -> HorizonRecord | None:
        """Take the measured state ``x`` (nx or 6N,) at ``t`` [s] and the track speeds ``u``
        (2N,) [m/s] applied from then on; solve when the window is full and ``every``
        periods have passed since the last solve.

        Returns
        -------
        HorizonRecord or None
            The solve's record, None if there was none.
        """
        n = self.model.n_mbc
        x = np.asarray(x, dtype=float)
        self._t.append(float(t))
        self._poses.append(np.concatenate([x[6 * j : 6 * j + 3] for j in range(n)]))
        self._u.append(np.asarray(u, dtype=float).ravel())
        self._count += 1
        if len(self._t) < self.samples or (self._count - self.samples) % self.every:
            return None
        return self._solve()

    def _window(self) -> RunLog:
        poses = np.array(self._poses)
        for j in range(self.model.n_mbc):  # headings continuous over the window
            poses[:, 3 * j + 2] = np.unwrap(poses[:, 3 * j + 2])
        return RunLog(np.array(self._t), np.array(self._u)[:-1], poses,
                      source="moving-horizon window")

    def _arrival(self) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """The keys' prior (centre and weight in prior scales) and the arrival cost
        (centre, information root; :func:`log_data`) of the window that ends now: the
        posterior of the window that ended at its first sample (module docstring), the
        drift added from that window's middle to this one's; the model file's prior and no
        arrival cost if there is none (the first window of a chain; after a misfit or a
        failed solve)."""
        scales = self.problem.theta_scales
        posterior = self._posteriors.get(self._count - (self.samples - 1))
        p = scales.size
        if posterior is None:
            return self.file_values / scales, np.ones(p), None
        centre, cov = posterior
        window = (self.samples - 1) * self.period
        cov = cov + np.diag(np.concatenate([np.full(cov.shape[0] - p, STATE_NOISE**2),
                                            np.full(p, self.options.drift**2 * window)]))
        try:
            lower = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            return self.file_values / scales, np.ones(p), None
        root = np.linalg.solve(lower, np.eye(cov.shape[0]))  # R^T R = cov^-1
        return centre[-p:], np.zeros(p), (centre, root)

    def _solve(self) -> HorizonRecord:
        tic = time.perf_counter()
        log = self._window()
        if self.problem is None:
            self.problem = build_problem(self.model, log, self.fit_options, arrival=True)
            self._jacobians = jacobians(self.problem)
            self._warm = self.problem.exact_solver()
        prior, weight, arrival = self._arrival()
        data = log_data(self.problem.layout, self.model, log, self.fit_options, prior, weight,
                        arrival)
        problem = replace(self.problem, data=data)
        u_blocks = data[problem.layout.slice("u")].reshape(self.model.nu, -1, order="F")
        h_blocks = data[problem.layout.slice("h")].reshape(1, -1, order="F")
        problem = replace(problem, commands=u_blocks, steps=h_blocks)
        shift = self._count - self._w_count
        w0 = None if self._w is None or shift >= self.samples else self._shifted(
            problem, log, shift)
        fit = solve(problem, self.model, log, self.theta, w0=w0, fallback=w0 is None,
                    solver=None if w0 is None else self._warm)
        gap = float(np.max(np.abs(np.asarray(problem.constraints(fit.w, data)))))
        weighted = channel_residuals(problem, fit.w) / problem.sigmas
        ratio = math.sqrt(float(np.sum(weighted**2))
                          / max(1, problem.n_measurements - problem.nx - problem.n_theta))
        usable = bool(np.all(np.isfinite(fit.w)) and gap <= FEASIBLE)
        m, nx, p = problem.nodes.size - 1, problem.nx, problem.n_theta
        last = np.concatenate([np.arange(m * nx, (m + 1) * nx),
                               np.arange(fit.w.size - p, fit.w.size)])  # last node, keys
        if usable:  # converged, or a feasible iterate of the iteration limit
            cov = covariance(problem, fit, self._jacobians, last)
            usable = bool(np.all(np.isfinite(cov)))
        status = fit.status
        if usable:  # a warm start for the next window, whatever it says of the floor
            self._w, self._w_count = fit.w, self._count
        if usable and ratio > MISFIT:  # no one floor explains the window: it changed
            status, usable = "misfit", False
            self._posteriors[self._count] = None  # the next arrival: the file's prior
        elif usable:
            self.theta = fit.theta
            self.std = np.sqrt(np.diag(cov)[-p:]) * problem.theta_scales
            self._posteriors[self._count] = (fit.w[last], cov)
        record = HorizonRecord(t=float(log.t[-1]), theta=self.theta.copy(),
                               std=self.std.copy(), success=usable, noise_ratio=ratio,
                               status=status, iterations=fit.iterations,
                               solve_time_s=time.perf_counter() - tic)
        self.records.append(record)
        return record

    def _shifted(self, problem: EstimationProblem, log: RunLog, k: int) -> np.ndarray:
        """The last usable solution moved on by the ``k`` samples since, the new end carried
        over the new samples by :attr:`EstimationProblem.propagate` at the estimate."""
        m = problem.nodes.size - 1
        nx, ne = problem.nx, problem.n_extra
        x_prev, _ = problem.split(self._w)
        c_prev = self._w[(m + 1) * nx : (m + 1) * nx + m * ne].reshape(m, ne)
        nodes = np.vstack([x_prev[k:], np.zeros((k, nx))])
        extras = np.vstack([c_prev[k:], np.zeros((k, ne))])
        for i in range(m + 1 - k, m + 1):
            nodes[i], extras[i - 1] = problem.propagate(
                nodes[i - 1], problem.commands[:, i - 1 : i], problem.steps[:, i - 1],
                self.theta)
        return problem.pack(nodes, self.theta, extras)

    def history(self) -> dict[str, np.ndarray]:
        """The records as arrays: ``t`` (R,), ``theta`` and ``std`` (R, p), ``success``,
        ``iterations``, ``solve_time_s`` (R,)."""
        rec = self.records
        p = len(self.keys)
        return {"t": np.array([r.t for r in rec]),
                "theta": np.array([r.theta for r in rec]).reshape(-1, p),
                "std": np.array([r.std for r in rec]).reshape(-1, p),
                "success": np.array([r.success for r in rec], dtype=bool),
                "iterations": np.array([r.iterations for r in rec]),
                "solve_time_s": np.array([r.solve_time_s for r in rec]),
                "noise_ratio": np.array([r.noise_ratio for r in rec])}

    def summary(self) -> dict:
        """Final estimate, its standard deviations and the solves' statistics (JSON-ready)."""
        h = self.history()
        times = h["solve_time_s"]
        return {
            "keys": list(self.keys),
            "file_values": self.file_values.tolist(),
            "final": self.theta.tolist(),
            "final_std": [None if not math.isfinite(s) else float(s) for s in self.std],
            "solves": int(times.size),
            "failed_solves": int((~h["success"]).sum()),
            "solve_time_s": ({"median": float(np.median(times)), "max": float(times.max())}
                             if times.size else None),
            "window_s": (self.samples - 1) * self.period,
            "every_s": self.every * self.period,
        }
