"""Nonlinear model-predictive path following of every MBC: centralized and decentralized.

:class:`NMPC` is a controller with the step protocol ``step(t, x) -> u`` (callable as ``u(t,
x)``, so it plugs into :func:`chs_ocp.sim.simulate`). Every control period it

1. lays out the reference over the horizon (:mod:`chs_ocp.mpc.reference`): by default every
   MBC along the mine path (reference points advancing at the scenario speed from each MBC's
   own progress, stopping at the end of the route, with the feed-forward track speeds of the
   path curvature); or the poses, track speeds and dolly positions of a planned maneuver
   (:class:`chs_ocp.mpc.reference.PlanReference`);
2. shifts the previous plan one period (the warm start of :mod:`chs_ocp.mpc.agent`; the first
   plan is the feed-forward rolled out through the kinematics) and, from its predicted body
   outlines, the separating line between every body and each of its nearest pillars
   (:func:`separating_planes`);
3. solves the program of :mod:`chs_ocp.mpc.program` (built once) and applies the first input.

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

Compiled code: ``compile = "auto"`` runs the program's derivative functions (gradient,
constraint Jacobian, Hessian of the Lagrangian) as C compiled with the system C compiler when
one exists (``$CC``, ``cc``, ``gcc``, ``clang``), cached on disk by
:mod:`chs_ocp.sim.codegen` (compiled by the first run, loaded in milliseconds by the next
ones), and falls back to CasADi's virtual machine, with a warning, when there is no compiler
or compilation fails; ``"jit"`` requires it, ``"none"`` never compiles.
"""

from __future__ import annotations

import functools
import time
import warnings
from collections.abc import Sequence

import numpy as np

from chs_ocp.mine.clearance import obstacles_near
from chs_ocp.mine.layout import MineLayout
from chs_ocp.mine.path import Path
from chs_ocp.mpc.agent import Agent
from chs_ocp.mpc.kinematic_model import KinematicParams, geometry_function, identify_kinematics
from chs_ocp.mpc.options import (
    MPCOptions,
    MPCStructure,
    StepRecord,
    accepted,
    compile_options,
    solver_options,
)
from chs_ocp.mpc.prediction import DynamicPrediction, KinematicPrediction
from chs_ocp.mpc.program import NlpLayout, Prediction, build_nlp
from chs_ocp.mpc.reference import PathReference, Reference
from chs_ocp.mpc.separation import obstacle, separating_planes
from chs_ocp.physics.model import Model
from chs_ocp.sim.codegen import CompileError, compiled_nlpsol
from chs_ocp.sim.interrupt import interruptible

__all__ = [
    "FIRST_PLAN_SOLVES",
    "NMPC",
    "MPCOptions",
    "MPCStructure",
    "StepRecord",
    "separating_planes",
]


FIRST_PLAN_SOLVES = 4
"""Solves (each of ``max_iter`` iterations, warm started by the last) allowed for an agent's
first plan, which has no previous plan to start from (a real-time iteration's first plan:
up to ``max_iter`` steps)."""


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
        ``options.design_radius`` (:func:`chs_ocp.mpc.kinematic_model.identify_kinematics`).
    stop_progress : sequence of float, optional
        Progress at which each MBC stops [m] (default: MBC 1 at the end of the path, the
        others at their initial distance behind it); the path reference's.
    reference : PathReference or PlanReference, optional
        What the MBCs track (default: the path, :class:`PathReference` at ``options.speed``).
    adaptive : bool
        Whether the kinematic coefficients are the programs' parameters
        (:meth:`update_kinematics`); else they are constants of the programs.

    Attributes
    ----------
    log : list of StepRecord
        One record per call of :meth:`step`.
    fallbacks : int
        Number of periods in which some agent used its fallback.
    halted : str or None
        Why and when the reference stopped the plan (``reference.halt``: a train too far
        from it; the reference then holds the planned poses there, at rest), or None.
    build_time_s : float
        Time to build the programs (and compile them, or load them from the cache) [s].

    Raises
    ------
    ValueError
        Options that do not fit the model or the path (naming the option): a dolly margin of
        half the travel or more, a reference speed whose feed-forward exceeds the track-speed
        limit in the tightest turn of the path.
    chs_ocp.mpc.kinematic_model.IdentificationError
        No steady turn of the model at the design speed and radius.
    RuntimeError
        ``compile = "jit"`` without a C compiler, or its compilation failing
        (:class:`chs_ocp.sim.codegen.CompileError`).
    """

    def __init__(self, model: Model, path: Path, layout: MineLayout | None = None,
                 options: MPCOptions | None = None,
                 kinematics: KinematicParams | None = None,
                 stop_progress: Sequence[float] | None = None,
                 reference: Reference | None = None, adaptive: bool = False) -> None:
        self.model = model
        self.adaptive = adaptive
        self.path = path
        self.options = opts = MPCOptions() if options is None else options
        dolly = model.params.dolly
        dolly_margin = dolly.end_zone_width if opts.dolly_margin is None else opts.dolly_margin
        if model.params.n_pig and not dolly_margin < 0.5 * (dolly.travel_max - dolly.travel_min):
            raise ValueError(f"MPCOptions.dolly_margin = {dolly_margin} m leaves no dolly "
                             f"travel (half the travel is "
                             f"{0.5 * (dolly.travel_max - dolly.travel_min)} m)")
        self.kinematics = kin = (identify_kinematics(model, opts.speed, opts.design_radius)
                                 if kinematics is None else kinematics)
        self._identified = kin
        if reference is not None and stop_progress is not None:
            raise ValueError("NMPC: stop_progress is the path reference's; a reference given "
                             "has its own stop points")
        if reference is None:
            kappa = float(np.max(np.abs(path.point(path.grid)[3])))
            needed = float(np.max(np.abs(kin.track_speeds(np.full(model.n_mbc, opts.speed),
                                                          np.full(model.n_mbc, kappa)))))
            if needed > opts.track_speed_max:
                raise ValueError(f"MPCOptions.speed = {opts.speed} m/s needs track speeds of "
                                 f"{needed:.3f} m/s in the tightest turn of the path (radius "
                                 f"{1.0 / kappa:.2f} m), above track_speed_max = "
                                 f"{opts.track_speed_max} m/s")
            reference = PathReference(model, path, kin, opts.period, opts.horizon, opts.speed,
                                      opts.track_speed_max, stop_progress)
        self.reference = reference
        self.obstacles = ([] if layout is None else
                          [obstacle(layout.obstacles()[k]) for k in
                           obstacles_near(layout, path, opts.obstacle_distance)])
        n = model.n_mbc
        groups = ([tuple(range(n))] if opts.structure is MPCStructure.CENTRALIZED
                  else [(i,) for i in range(n)])
        start = time.perf_counter()
        plugin, solver_opts = solver_options(opts)
        compiled = compile_options(opts.compile)
        self._agents = []
        for free in groups:
            prediction = self._prediction(free)
            self._agents.append(Agent(
                self._build(prediction, free, plugin, solver_opts, compiled, dolly_margin),
                prediction, np.concatenate([np.arange(3 * i, 3 * i + 3) for i in free]),
                np.concatenate([np.arange(2 * i, 2 * i + 2) for i in free])))
        self.build_time_s = time.perf_counter() - start
        self._geometry = geometry_function(model).map(opts.horizon + 1)
        self.reset()

    def _prediction(self, free: tuple[int, ...]) -> Prediction:
        opts = self.options
        if opts.prediction == "dynamic":
            return DynamicPrediction(self.model, opts.period, opts.collocation_degree,
                                     opts.traction_limit, opts.pin_force_max)
        return KinematicPrediction(self.kinematics, free, opts.period,
                                   parametric=self.adaptive)

    def _build(self, prediction, free, plugin, solver_opts, compiled,
               dolly_margin) -> NlpLayout:
        opts = self.options
        kwargs = dict(period=opts.period, horizon=opts.horizon, n_planes=opts.n_planes,
                      track_speed_max=opts.track_speed_max,
                      track_accel_max=opts.track_accel_max, margin=opts.margin,
                      dolly_margin=dolly_margin, weights=opts.weights, soft=opts.soft,
                      solver=plugin, hessian=opts.hessian_approximation())
        if compiled:
            try:
                return build_nlp(self.model, prediction, free, solver_options=solver_opts,
                                 nlpsol=functools.partial(compiled_nlpsol, **compiled),
                                 **kwargs)
            except CompileError as exc:
                if opts.compile == "jit":
                    raise
                warnings.warn(f"NMPC: compilation failed ({exc}); running in CasADi's "
                              "virtual machine", RuntimeWarning, stacklevel=3)
        return build_nlp(self.model, prediction, free, solver_options=solver_opts, **kwargs)

    # ------------------------------------------------------------------ state of the loop
    def update_kinematics(self, kin: KinematicParams) -> None:
        """Predict with other kinematic coefficients from the next period on (identified at
        a floor estimated online): the programs take them as parameters, nothing is built
        again; the path reference's feed-forward and sideslip use them too. The dynamic
        prediction keeps the model file's floor."""
        if not self.adaptive:
            raise ValueError("NMPC.update_kinematics: the controller was built with "
                             "adaptive=False (its coefficients are constants)")
        self.kinematics = kin
        for agent in self._agents:
            if isinstance(agent.prediction, KinematicPrediction):
                agent.prediction.update(kin)
        if isinstance(self.reference, PathReference):
            self.reference.kinematics = kin

    def reset(self) -> None:
        """Forget the plans, the applied input and coefficients updated since the start (a
        new run)."""
        if self.adaptive:
            self.update_kinematics(self._identified)
        self.reference.reset()
        self._u_applied: np.ndarray | None = None
        for agent in self._agents:
            agent.forget()
        self.log: list[StepRecord] = []
        self.fallbacks = 0
        self.halted: str | None = None

    def __call__(self, t: float, x) -> np.ndarray:
        return self.step(t, x)

    @property
    def stop_progress(self) -> np.ndarray | None:
        """Progress at which each MBC stops (N,) [m] (the path reference's is set by the
        first step by default)."""
        return self.reference.stop_progress

    # ------------------------------------------------------------------ one period
    def _prepare(self, x: np.ndarray):
        """Reference, warm starts and separating lines of this period."""
        opts = self.options
        q = x[: 6 * self.model.n_mbc].reshape(self.model.n_mbc, 6)[:, :3].ravel()
        ref = self.reference(q)
        u_ff = ref.tracks
        guess_q = np.empty((opts.horizon + 1, q.size))
        starts = []
        for agent in self._agents:
            states, u, extra = agent.guess(agent.prediction.measured(x), u_ff[:, agent.cols_u])
            guess_q[:, agent.cols_q] = agent.prediction.poses(states)
            starts.append((states, u, extra))
        corners = np.asarray(self._geometry(guess_q.T)[1])  # (B, 8 (K+1))
        bodies = corners.shape[0]
        corners = corners.reshape(bodies, opts.horizon + 1, 4, 2).transpose(1, 0, 2, 3)
        planes, _ = separating_planes(corners, self.obstacles, opts.n_planes)
        return ref, u_ff, guess_q, starts, planes

    def _solve(self, agent: Agent, prepared, start) -> tuple[bool, str, dict | None, int]:
        """Solve one agent's program: (accepted, status, solution, iterations)."""
        ref, u_ff, guess_q, _, planes = prepared
        layout, cols_u = agent.layout, agent.cols_u
        free = list(layout.free)
        states, guess_u, extra = start
        p = layout.parameters.pack(q0=states[0], poses=guess_q,
                                   u_prev=self._u_applied[cols_u], ref=ref.poses[:, free],
                                   u_ff=u_ff[:, cols_u],
                                   dolly_ref=ref.dollies[:, list(layout.links)],
                                   planes=planes[:, list(layout.bodies)],
                                   model=agent.prediction.values)
        start = agent.warm_start(states, guess_u, extra, self._u_applied[cols_u])
        x0, lam_x0, lam_g0 = start["x0"], start["lam_x0"], start["lam_g0"]
        # the first plan (no warm start yet) may take more than one solve's iterations (a
        # real-time iteration: up to max_iter steps)
        first = agent.plan_q is None
        attempts = (1 if not first else self.options.iteration_limit() if self.options.rti
                    else FIRST_PLAN_SOLVES)
        iterations = 0
        for _ in range(attempts):
            with interruptible():  # Ctrl-C inside the solver: stop the run, not a fallback
                sol = layout.solver(x0, p, layout.lbx, layout.ubx, layout.lbg, layout.ubg,
                                    lam_x0, lam_g0)
            stats = layout.solver.stats()
            iterations += int(stats.get("iter_count", 0))
            ok = accepted(self.options, stats, sol, layout)
            if ok or stats.get("return_status") != "Maximum_Iterations_Exceeded":
                break
            x0, lam_x0, lam_g0 = sol["x"], sol["lam_x"], sol["lam_g"]
        return ok, str(stats.get("return_status", "unknown")), sol, iterations

    def step(self, t: float, x) -> np.ndarray:
        """Track speeds (2N,) [m/s] for the measured state ``x`` (6N, or a plant's state with
        extra states after the 6N, which the controller does not use) at time ``t`` [s].

        Never raises: a failed solve, or an error anywhere in the period, is a fallback of
        the agents concerned (recorded in :attr:`log`). Once the reference says the train
        must stop (:attr:`halted`), it holds the train at the planned poses where the plan
        stopped, from the next period on.
        """
        opts = self.options
        step_start = time.perf_counter()
        x = np.asarray(x, dtype=float).ravel()
        if self._u_applied is None:  # first period: the tracks as they move now
            plant = x[: 6 * self.model.n_mbc]
            self._u_applied = np.clip(self.kinematics.tracks_for(plant[3::6], plant[5::6]),
                                      -opts.track_speed_max, opts.track_speed_max)
        try:
            prepared, failure = self._prepare(x), ""
        except Exception as exc:
            prepared, failure = None, f"error: {type(exc).__name__}: {exc}"
        if self.halted is None and prepared is not None:  # at this period's phase
            q = x[: 6 * self.model.n_mbc].reshape(-1, 6)[:, :3].ravel()
            reason = self.reference.halt(q)
            if reason:  # from the next period on: the planned poses there, at rest
                self.halted = f"at t = {t:.1f} s, {reason}"
                self.reference.hold()
        u = np.empty_like(self._u_applied)
        elapsed, iterations, statuses, kinds, slack = 0.0, 0, [], [], 0.0
        for a, agent in enumerate(self._agents):
            ok, status, sol = False, failure, None
            if prepared is not None:
                begin = time.perf_counter()
                try:
                    ok, status, sol, its = self._solve(agent, prepared, prepared[3][a])
                    iterations += its
                except Exception as exc:
                    status = f"error: {type(exc).__name__}: {str(exc).splitlines()[0]}"
                elapsed += time.perf_counter() - begin
            statuses.append((status, ok))
            if ok:
                variables = agent.layout.variables
                agent.plan_q = variables.view(sol["x"], "q").copy()
                agent.plan_u = variables.view(sol["x"], "u").copy()
                agent.plan_c = variables.view(sol["x"], "c").copy()
                agent.plan_slack = variables.view(sol["x"], "slack").copy()
                agent.lam_x, agent.lam_g, agent.age = sol["lam_x"], sol["lam_g"], 0
                u[agent.cols_u] = agent.plan_u[0]
                slack = max(slack, float(np.max(agent.plan_slack, initial=0.0)))
            else:
                u[agent.cols_u], kind = self._fallback(agent)
                kinds.append(kind)
        if kinds:
            self.fallbacks += 1
        u = np.clip(u, -opts.track_speed_max, opts.track_speed_max)
        self._u_applied = u
        self.log.append(StepRecord(
            float(t), elapsed, iterations,
            next((s for s, good in statuses if not good), statuses[0][0]),
            "stop" if "stop" in kinds else (kinds[0] if kinds else ""), slack,
            time.perf_counter() - step_start))
        return u

    def _fallback(self, agent: Agent) -> tuple[np.ndarray, str]:
        """The agent's next input of its last good plan, else a ramp of its tracks to rest."""
        agent.lam_x = agent.lam_g = None
        if agent.plan_u is not None:
            agent.age += 1
            if agent.age < len(agent.plan_u):
                return agent.plan_u[agent.age], "shifted_plan"
        rate = self.options.track_accel_max * self.options.period
        previous = self._u_applied[agent.cols_u]
        return previous - np.clip(previous, -rate, rate), "stop"

    # ------------------------------------------------------------------ reporting
    def statistics(self) -> dict:
        """Solve-time percentiles (over every period, and over the periods after the first,
        whose plan starts cold), iterations and fallbacks over the run so far."""
        if not self.log:
            return {"steps": 0, "fallbacks": self.fallbacks}

        def spread(values) -> dict:
            v = np.asarray(values, dtype=float)
            return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
                    "max": float(np.max(v)), "mean": float(np.mean(v))}

        later = self.log[1:] or self.log
        return {
            "steps": len(self.log),
            "solve_time_s": spread([r.solve_time_s for r in self.log]),
            # the first plan has no warm start (up to FIRST_PLAN_SOLVES solves)
            "first_solve_time_s": self.log[0].solve_time_s,
            "solve_time_after_first_s": spread([r.solve_time_s for r in later]),
            "step_time_s": spread([r.step_time_s for r in self.log]),
            "iterations": {"median": float(np.median([r.iterations for r in self.log])),
                           "max": int(max(r.iterations for r in self.log))},
            "fallbacks": self.fallbacks,
            "fallback_kinds": {k: sum(r.fallback == k for r in self.log)
                               for k in ("shifted_plan", "stop")},
            "max_slack_m": float(max(r.max_slack for r in self.log)),
            "build_time_s": self.build_time_s,
        }
