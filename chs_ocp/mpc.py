"""Nonlinear model-predictive path following of every MBC: centralized and decentralized.

:class:`NMPC` is a controller with the step protocol ``step(t, x) -> u`` (callable as ``u(t,
x)``, so it plugs into :func:`chs_ocp.simulate`). Every control period it

1. projects every MBC on the mine path (:class:`chs_ocp.pathfollow.PathTracker`) and lays out
   the reference over the horizon: reference points advancing at the scenario speed from each
   MBC's own progress (stopping at the end of the route), with the feed-forward track speeds
   of the path curvature (:meth:`chs_ocp.mpc_model.KinematicParams.track_speeds`);
2. shifts the previous plan one period (the warm start; the first plan is the feed-forward
   rolled out through the kinematics) and, from its predicted body outlines, the separating
   line between every body and each of its nearest pillars (:func:`separating_planes`);
3. solves the program of :mod:`chs_ocp.mpc_nlp` (built once) and applies the first input.

Structures (:class:`MPCOptions` ``structure``):

- ``"centralized"``: one program over the whole chain;
- ``"decentralized"``: one agent per MBC, as the seed chooses, each optimizing its own track
  speeds with its own program; the poses of the other MBCs over the horizon are their shared
  predictions of the previous period (shifted; Jacobi iteration), and every agent keeps the
  dollies and pigs at its pin and on its boom within limits and clear of the pillars.

Solvers: ``"ipopt"`` (interior point, to convergence), ``"sqp"`` (CasADi ``sqpmethod`` with the
QP solver ``qp_solver``: ``"osqp"``, ``"qpoases"`` or ``"qrqp"``), and the real-time
iteration ``rti = True``: one SQP step per period from the shifted plan (Diehl et al. 2005).

A failed solve (solver status, an exception, a non-finite plan) triggers the fallback: the
next input of the last good plan (the plan shifted), and once that plan is used up a
controlled stop (every track speed ramped to zero at the acceleration limit). Each fallback
is counted and recorded in :attr:`NMPC.log`; the controller never raises from ``step``.

Compiled code: ``compile = "auto"`` JIT-compiles the program's functions with the system C
compiler when one exists (``cc``/``gcc``/``clang`` on ``PATH``) and falls back to CasADi's
virtual machine, with a warning, when none does or compilation fails; ``"jit"`` requires it,
``"none"`` never compiles.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from chs_ocp.clearance import obstacles_near
from chs_ocp.mine import MineLayout
from chs_ocp.model import Model
from chs_ocp.mpc_model import (
    KinematicParams,
    geometry_function,
    identify_kinematics,
    kinematic_step,
)
from chs_ocp.mpc_nlp import NlpLayout, build_nlp
from chs_ocp.mpc_options import (
    MPCOptions,
    MPCStructure,
    StepRecord,
    accepted,
    compile_options,
    solver_options,
)
from chs_ocp.path import Path
from chs_ocp.pathfollow import PathTracker
from chs_ocp.separation import separating_planes

__all__ = [
    "NMPC",
    "MPCOptions",
    "MPCStructure",
    "StepRecord",
    "separating_planes",
]

@dataclass
class _Agent:
    """One program and its warm start (the centralized controller has one agent)."""

    layout: NlpLayout
    w: np.ndarray | None = None
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None


class NMPC:
    """Path-following NMPC of a train along a mine path (module docstring).

    Parameters
    ----------
    model : Model
        The controller's model of the train (nominal parameters; the plant may differ).
    path : Path
        The mine path every MBC follows.
    layout : MineLayout, optional
        The mine (clearance constraints to its pillars and barriers); None: no clearance rows.
    options : MPCOptions, optional
        Options.
    kinematics : KinematicParams, optional
        Prediction kinematics; default identified from ``model`` at ``options.speed`` and
        ``options.design_radius`` (:func:`chs_ocp.mpc_model.identify_kinematics`).
    stop_progress : sequence of float, optional
        Progress at which each MBC stops [m] (default: MBC 1 at the end of the path, the
        others at their initial distance behind it).

    Attributes
    ----------
    log : list of StepRecord
        One record per call of :meth:`step`.
    fallbacks : int
        Number of periods in which the fallback was used.
    build_time_s : float
        Time to build (and compile) the programs [s].
    """

    def __init__(self, model: Model, path: Path, layout: MineLayout | None = None,
                 options: MPCOptions | None = None,
                 kinematics: KinematicParams | None = None,
                 stop_progress: Sequence[float] | None = None) -> None:
        self.model = model
        self.path = path
        self.options = opts = MPCOptions() if options is None else options
        self.kinematics = (identify_kinematics(model, opts.speed, opts.design_radius)
                           if kinematics is None else kinematics)
        self._stop = None if stop_progress is None else np.asarray(stop_progress, float)
        self.obstacles = ([] if layout is None else
                          [layout.obstacles()[k] for k in
                           obstacles_near(layout, path, opts.obstacle_distance)])
        n = model.n_mbc
        groups = ([tuple(range(n))] if opts.structure is MPCStructure.CENTRALIZED
                  else [(i,) for i in range(n)])
        dolly = model.params.dolly
        dolly_margin = dolly.end_zone_width if opts.dolly_margin is None else opts.dolly_margin
        start = time.perf_counter()
        plugin, solver_opts = solver_options(opts)
        compiled = compile_options(opts.compile)
        self._agents = [_Agent(self._build(free, plugin, solver_opts, compiled, dolly_margin))
                        for free in groups]
        self.build_time_s = time.perf_counter() - start
        self._geometry = geometry_function(model).map(opts.horizon + 1)
        self._rollout = kinematic_step(self.kinematics, opts.period)
        self.log: list[StepRecord] = []
        self.fallbacks = 0
        self.reset()

    def _build(self, free, plugin, solver_opts, compiled, dolly_margin) -> NlpLayout:
        opts = self.options
        kwargs = dict(period=opts.period, horizon=opts.horizon, n_planes=opts.n_planes,
                      track_speed_max=opts.track_speed_max,
                      track_accel_max=opts.track_accel_max, margin=opts.margin,
                      dolly_margin=dolly_margin, weights=opts.weights, soft=opts.soft,
                      solver=plugin)
        if compiled:
            try:
                return build_nlp(self.model, self.kinematics, free,
                                 solver_options={**solver_opts, **compiled}, **kwargs)
            except RuntimeError as exc:
                if opts.compile == "jit":
                    raise
                warnings.warn(f"NMPC: compilation failed ({str(exc).splitlines()[0]}); "
                              "running in CasADi's virtual machine", RuntimeWarning,
                              stacklevel=3)
        return build_nlp(self.model, self.kinematics, free, solver_options=solver_opts,
                         **kwargs)

    # ------------------------------------------------------------------ state of the loop
    def reset(self) -> None:
        """Forget the plans and the applied input (a new run)."""
        n, k = self.model.n_mbc, self.options.horizon
        self._tracker = PathTracker(self.model, self.path)
        self._plan_q: np.ndarray | None = None  # (K+1, 3N) predicted poses of every MBC
        self._plan_u: np.ndarray | None = None  # (K, 2N)
        self._plan_age = 0
        self._u_applied = np.zeros(2 * n)
        self._stop_at = self._stop
        self._slack = np.zeros(k + 1)
        for agent in self._agents:
            agent.w = agent.lam_x = agent.lam_g = None
        self.log = []
        self.fallbacks = 0

    def __call__(self, t: float, x) -> np.ndarray:
        return self.step(t, x)

    @property
    def stop_progress(self) -> np.ndarray | None:
        """Progress at which each MBC stops (N,) [m] (set by the first step by default)."""
        return self._stop_at

    # ------------------------------------------------------------------ the reference
    def _reference(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reference points (K+1, N, 3) and feed-forward track speeds (K, 2N)."""
        opts, n = self.options, self.model.n_mbc
        s0 = self._tracker.errors(np.column_stack([q.reshape(n, 3), np.zeros((n, 3))])
                                  .ravel()).s
        if self._stop_at is None:
            self._stop_at = self.path.length - (s0[0] - s0)
        steps = np.arange(opts.horizon + 1)[:, None] * opts.period * opts.speed
        s = np.minimum(s0[None, :] + steps, self._stop_at[None, :])
        s = np.maximum(s, s0[None, :])
        x, y, psi, kappa = self.path.point(s)
        theta = q.reshape(n, 3)[:, 2]
        psi = psi + 2.0 * np.pi * np.round((theta - psi[0]) / (2.0 * np.pi))
        speed = np.diff(s, axis=0) / opts.period
        u_ff = self.kinematics.track_speeds(speed, kappa[:-1])
        return np.stack([x, y, psi], axis=-1), np.clip(u_ff, -opts.track_speed_max,
                                                        opts.track_speed_max)

    def _guess(self, q: np.ndarray, u_ff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shifted previous plan, or the feed-forward rolled out (poses (K+1, 3N), u (K, 2N))."""
        if self._plan_q is not None:  # the plan one period on, its last pose rolled out
            u = np.vstack([self._plan_u[1:], self._plan_u[-1:]])
            last = np.asarray(self._rollout(self._plan_q[-1], u[-1])).ravel()
            poses = np.vstack([self._plan_q[1:], last[None]])
            poses[0] = q  # re-anchored at the measurement
            return poses, u
        poses = [q]
        for k in range(self.options.horizon):
            poses.append(np.asarray(self._rollout(poses[-1], u_ff[k])).ravel())
        return np.array(poses), u_ff

    # ------------------------------------------------------------------ one period
    def step(self, t: float, x) -> np.ndarray:
        """Track speeds (2N,) [m/s] for the measured state ``x`` (6N,) at time ``t`` [s]."""
        opts, n = self.options, self.model.n_mbc
        q = np.asarray(x, dtype=float).reshape(n, 6)[:, :3].ravel()
        ref, u_ff = self._reference(q)
        guess_q, guess_u = self._guess(q, u_ff)
        corners = np.asarray(self._geometry(guess_q.T)[1])  # (B, 8 (K+1))
        n_bodies = corners.shape[0]
        corners = corners.reshape(n_bodies, opts.horizon + 1, 8).transpose(1, 0, 2)
        planes, _ = separating_planes(corners.reshape(opts.horizon + 1, n_bodies, 4, 2),
                                      self.obstacles, opts.n_planes)
        new_q, new_u = guess_q.copy(), guess_u.copy()
        elapsed, iterations, statuses, ok, slack = 0.0, 0, [], True, 0.0
        for agent in self._agents:
            layout = agent.layout
            free = list(layout.free)
            cols_q = np.concatenate([np.arange(3 * i, 3 * i + 3) for i in free])
            cols_u = np.concatenate([np.arange(2 * i, 2 * i + 2) for i in free])
            p = layout.parameters.pack(
                poses=guess_q, u_prev=self._u_applied[cols_u], ref=ref[:, free],
                u_ff=u_ff[:, cols_u], planes=planes[:, list(layout.bodies)])
            if agent.w is None:
                agent.w = layout.variables.pack(q=guess_q[:, cols_q], u=guess_u[:, cols_u])
            else:
                agent.w = self._shift(layout, agent.w, q[cols_q])
            begin = time.perf_counter()
            try:
                sol = layout.solver(agent.w, p, layout.lbx, layout.ubx, layout.lbg,
                                    layout.ubg, agent.lam_x, agent.lam_g)
                stats = layout.solver.stats()
                status = str(stats.get("return_status", "unknown"))
                success = accepted(opts, stats, sol)
                iterations += int(stats.get("iter_count", 0))
            except RuntimeError as exc:  # a solver that throws: counted, never raised
                status, success, sol = f"error: {str(exc).splitlines()[0]}", False, None
            elapsed += time.perf_counter() - begin
            statuses.append((status, success))
            if not success:
                ok = False
                agent.w = agent.lam_x = agent.lam_g = None
                continue
            agent.w, agent.lam_x, agent.lam_g = sol["x"], sol["lam_x"], sol["lam_g"]
            new_q[:, cols_q] = layout.variables.view(sol["x"], "q")
            new_u[:, cols_u] = layout.variables.view(sol["x"], "u")
            slack = max(slack, float(np.max(layout.variables.view(sol["x"], "slack"),
                                            initial=0.0)))
        fallback = ""
        if ok:
            self._plan_q, self._plan_u, self._plan_age = new_q, new_u, 0
            u = new_u[0]
        else:
            u, fallback = self._fallback()
        u = np.clip(u, -opts.track_speed_max, opts.track_speed_max)
        self._u_applied = u
        self.log.append(StepRecord(float(t), elapsed, iterations,
                                   next((s for s, good in statuses if not good), statuses[0][0]),
                                   fallback, slack))
        return u

    def _shift(self, layout: NlpLayout, w: np.ndarray, q0: np.ndarray) -> np.ndarray:
        """The previous solution of one agent shifted by one period (its warm start)."""
        shifted = w.copy()
        for name in ("q", "u", "slack"):
            block = layout.variables.view(shifted, name)
            block[:-1] = block[1:].copy()
        layout.variables.view(shifted, "q")[0] = q0
        return shifted

    def _fallback(self) -> tuple[np.ndarray, str]:
        """Next input of the last good plan, else a ramp of every track to rest."""
        self.fallbacks += 1
        self._plan_age += 1
        if self._plan_u is not None and self._plan_age < len(self._plan_u):
            return self._plan_u[self._plan_age], "shifted_plan"
        rate = self.options.track_accel_max * self.options.period
        return self._u_applied - np.clip(self._u_applied, -rate, rate), "stop"

    # ------------------------------------------------------------------ reporting
    def statistics(self) -> dict:
        """Solve-time percentiles, iterations and fallbacks over the run so far."""
        times = np.array([r.solve_time_s for r in self.log])
        if not times.size:
            return {"steps": 0, "fallbacks": self.fallbacks}
        return {
            "steps": len(self.log),
            "solve_time_s": {"median": float(np.median(times)),
                             "p95": float(np.percentile(times, 95)),
                             "max": float(np.max(times)), "mean": float(np.mean(times))},
            "iterations": {"median": float(np.median([r.iterations for r in self.log])),
                           "max": int(max(r.iterations for r in self.log))},
            "fallbacks": self.fallbacks,
            "fallback_kinds": {k: sum(r.fallback == k for r in self.log)
                               for k in ("shifted_plan", "stop")},
            "max_slack_m": float(max(r.max_slack for r in self.log)),
            "build_time_s": self.build_time_s,
        }


