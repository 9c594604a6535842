"""Closed-loop NMPC on the full nonlinear plant: measurement noise, logging and metrics.

The plant is :func:`chs_ocp.sim.simulate.simulate` of the full chain model (CVODES, its own
adaptive step, reltol 1e-6) under a zero-order hold of one control period; its parameters may
differ from the controller's (terrain mismatch). The controller sees the state through
:class:`NoisySensor` (Gaussian noise on the poses and velocities, seeded: the same inputs
give the same run). :func:`run_nmpc` returns the simulation with the controller's log as
outputs and every metric the NMPC reports.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from chs_ocp.config.declare import declared, integer, quantity
from chs_ocp.control.pathfollow import run_closed_loop
from chs_ocp.estimate.horizon import MovingHorizonEstimator
from chs_ocp.mine.clearance import exact_clearances
from chs_ocp.mine.layout import MineLayout
from chs_ocp.mpc.controller import NMPC
from chs_ocp.mpc.guard import SteeringGuard
from chs_ocp.mpc.kinematic_model import IdentificationError, identify_kinematics
from chs_ocp.mpc.limits import active_limits
from chs_ocp.mpc.reference import PlanReference
from chs_ocp.physics.model import Model
from chs_ocp.sim.interrupt import interruptible
from chs_ocp.sim.results import Result

__all__ = ["NoiseSpec", "NoisySensor", "estimation_metrics", "run_nmpc"]


@declared
class NoiseSpec:
    """Standard deviations of the measurement noise (white, Gaussian, per period);
    ``[mpc.noise]`` of a scenario.

    Attributes
    ----------
    position : float
        On ``X_i, Y_i`` [m].
    heading_deg : float
        On ``theta_i`` [deg].
    velocity : float
        On ``vx_i, vy_i`` [m/s] (and ``omega_i``, in rad/s, scaled by 1 m).
    seed : int
        Seed of the generator.
    """

    position: float = quantity("m", "standard deviation of the measured positions",
                               default=0.0, ge=0.0, le=10.0, usual=(0.0, 0.5))
    heading_deg: float = quantity("deg", "standard deviation of the measured headings",
                                  default=0.0, ge=0.0, le=90.0, usual=(0.0, 5.0))
    velocity: float = quantity("m/s", "standard deviation of the measured velocities",
                               default=0.0, ge=0.0, le=5.0, usual=(0.0, 0.5))
    seed: int = integer("seed of the noise generator", default=0, ge=0, le=2**32 - 1)

    def sigma(self, n_mbc: int) -> np.ndarray:
        """Standard deviation of every state component (6N,)."""
        one = [self.position, self.position, math.radians(self.heading_deg),
               self.velocity, self.velocity, self.velocity]
        return np.tile(one, n_mbc)


class NoisySensor:
    """``u(t, x)`` that passes ``x`` plus noise to a controller (step protocol).

    Parameters
    ----------
    controller : NMPC
        The controller.
    noise : NoiseSpec
        The noise.
    estimator : MovingHorizonEstimator, optional
        The floor's estimator, given every measured state and the input it got.
    guard : bool
        With an estimator: check each of its estimates with a :class:`SteeringGuard`.
    adapt : bool
        With an estimator and a controller built ``adaptive``: identify the kinematics again
        at each of its estimates and give them to the controller (:attr:`adaptations`).
    """

    def __init__(self, controller: NMPC, noise: NoiseSpec,
                 estimator: MovingHorizonEstimator | None = None, guard: bool = False,
                 adapt: bool = False) -> None:
        self.controller = controller
        self.noise = noise
        self.estimator = estimator
        opts = controller.options
        self.guard = (SteeringGuard(controller.model, controller.reference, opts.speed,
                                    opts.track_speed_max)
                      if guard and estimator is not None else None)
        self.adapt = adapt and estimator is not None and controller.adaptive
        self.reset()

    def reset(self) -> None:
        """Restart the noise sequence, the controller and the estimator."""
        self._rng = np.random.default_rng(self.noise.seed)
        self.controller.reset()
        self.adaptations: list[dict] = []
        if self.estimator is not None:
            self.estimator.reset()

    def step(self, t: float, x) -> np.ndarray:
        """The controller's input for the measured state (which the estimator, if any, takes
        with that input)."""
        x = np.asarray(x, dtype=float)
        sigma = self.noise.sigma(self.controller.model.n_mbc)  # on the 6N plant states
        sigma = np.concatenate([sigma, np.zeros(x.size - sigma.size)])  # no extra-state noise
        measured = x + sigma * self._rng.standard_normal(x.shape)
        u = self.controller.step(t, measured)
        if self.estimator is not None:
            with interruptible():
                record = self.estimator.update(t, measured, u)
                if record is not None and record.success:
                    keys = self.estimator.fit_options.floor_keys
                    floor = {f"terrain.{k}": float(v)
                             for k, v in zip(keys, record.theta, strict=True)}
                    if self.guard is not None:
                        self.guard.check(t, floor)
                    if self.adapt:
                        self._adapt(t, floor)
        return u

    def _adapt(self, t: float, floor: dict[str, float]) -> None:
        """Identify the kinematics at ``floor`` and predict with them (kept as they were if
        the floor has no steady turn at the design point)."""
        controller = self.controller
        opts = controller.options
        entry: dict = {"t_s": float(t), "floor": dict(floor)}
        try:
            kin = identify_kinematics(controller.model.with_terrain(floor), opts.speed,
                                      opts.design_radius)
        except IdentificationError as exc:
            entry["error"] = str(exc).splitlines()[0]
        else:
            controller.update_kinematics(kin)
            entry.update(alpha=list(kin.alpha), chi=list(kin.chi),
                         icr_offset=list(kin.icr_offset))
        self.adaptations.append(entry)

    __call__ = step


def _log_outputs(controller: NMPC, n: int) -> dict[str, np.ndarray]:
    """Per-period controller records as outputs of length ``n`` (the last sample repeated)."""
    log = controller.log
    codes = {"": 0.0, "shifted_plan": 1.0, "stop": 2.0}
    columns = {
        "mpc_solve_time_s": [r.solve_time_s for r in log],
        "mpc_iterations": [float(r.iterations) for r in log],
        "mpc_max_slack_m": [r.max_slack for r in log],
        "mpc_fallback": [codes[r.fallback] for r in log],
    }
    out = {}
    for name, values in columns.items():
        v = np.full(n, np.nan)
        v[: min(n, len(values))] = values[:n]
        if len(values) and len(values) < n:
            v[len(values):] = values[-1]
        out[name] = v
    return out


def _plan_tracking(reference: PlanReference, log_t: np.ndarray, result: Result,
                   n_mbc: int) -> tuple[dict[str, np.ndarray], dict]:
    """Outputs ``plan_phase_s``, ``plan_x_i``, ``plan_y_i`` (MBC i's planned position at the
    controller's phase) and ``plan_error_i`` (the distance of its centre from there), and
    their metrics."""
    motion = reference.motion
    phases = np.asarray(reference.phases)  # one per period (fewer if a period failed early)
    phase = np.interp(result.t, log_t[: phases.size], phases)
    after = np.flatnonzero(result.t > log_t[phases.size - 1] + 1e-9)  # the final sample
    if not reference.held:
        for k in after:  # no period started there: the phase of the measured poses
            phase[k] = reference.phase(result.x[k, : 6 * n_mbc].reshape(n_mbc, 6)[:, :3])
    planned, _, _ = motion.at(phase)
    error = np.hypot(result.x[:, 0 : 6 * n_mbc : 6] - planned[:, :, 0],
                     result.x[:, 1 : 6 * n_mbc : 6] - planned[:, :, 1])
    outputs = {"plan_phase_s": phase,
               **{f"plan_error_{i + 1}": error[:, i] for i in range(n_mbc)},
               **{f"plan_{c}_{i + 1}": planned[:, i, k] for i in range(n_mbc)
                  for k, c in enumerate("xy")}}
    # the end reached: within one period of plan time of it (the phase takes the plan's
    # sample times, and a train stops just short of or past the final poses)
    end_tol = max(reference.rate * reference.period, float(np.max(np.diff(motion.t))))
    reached = np.flatnonzero(phases >= motion.duration - end_tol)
    end = float(log_t[reached[0]]) if reached.size else None
    run_duration = motion.duration / reference.rate  # the plan at the reference's rate
    metrics = {
        "plan_duration_s": run_duration,
        "plan_lead_in_s": motion.lead_in_s,
        "plan_rms_error_m": np.sqrt(np.mean(error**2, axis=0)).tolist(),
        "plan_max_error_m": error.max(axis=0).tolist(),
        "plan_end_reached_s": end,
        "plan_delay_s": None if end is None else end - run_duration,
    }
    return outputs, metrics


def run_nmpc(
    plant: Model,
    controller: NMPC,
    x0,
    t_final: float,
    layout: MineLayout | None = None,
    noise: NoiseSpec | None = None,
    progress: Callable[..., None] | None = None,
    route_tolerance: float = 1.0,
    estimator: MovingHorizonEstimator | None = None,
) -> Result:
    """Run the NMPC on the plant and measure it.

    Parameters
    ----------
    plant : Model
        The plant (may differ from ``controller.model``).
    controller : NMPC
        The controller (reset first).
    x0 : array_like, shape (nx,)
        Initial state of the plant.
    t_final : float
        Duration [s].
    layout : MineLayout, optional
        The mine: exact clearances over time and ``min_clearance_m``.
    noise : NoiseSpec, optional
        Measurement noise (default none).
    progress : callable, optional
        ``progress(step, t, t_final, detail=...)``, the detail being the last period's solve
        time, status and the fallback count.
    route_tolerance : float
        The route is completed when every MBC's final progress is within this of its stop
        point (``controller.stop_progress``) [m].
    estimator : MovingHorizonEstimator, optional
        The floor estimated beside the NMPC: outputs ``floor_<key>`` (the estimate in use at
        every sample; the model file's before the first window) and ``floor_<key>_low``,
        ``floor_<key>_high`` (its 95 % interval), ``plant_<key>`` (the plant's value), and the
        metric ``estimation`` (:func:`estimation_metrics`); with its ``guard`` option the
        :class:`chs_ocp.mpc.guard.SteeringGuard` checks every estimate (metric
        ``steering_guard``; a stop in force means the route was not completed), with its
        ``adapt`` option the kinematics identified again at every estimate (metric
        ``adaptation``: updates, the estimates at which they were kept, the last ones; the
        metadata's ``controller.kinematics`` are the last ones used).

    Returns
    -------
    Result
        The simulation, ``kind = "mpc"``, with outputs ``s_i``, ``ey_i``, ``epsi_i``
        (:func:`chs_ocp.control.pathfollow.run_closed_loop`),
        ``clearance_mbc_i``, ``clearance_pig_i`` (with a layout), ``mpc_solve_time_s``,
        ``mpc_iterations``, ``mpc_max_slack_m``, ``mpc_fallback`` (0 none, 1 shifted plan,
        2 stop), with a plan reference ``plan_phase_s``,
        ``plan_x_i``, ``plan_y_i`` (the planned position at the phase) and ``plan_error_i``
        (the centre's distance from it [m]); metrics of
        :func:`chs_ocp.control.pathfollow.path_metrics` plus
        ``control_period_s``, ``solve_time_s`` (``median``, ``p95``, ``max``, ``mean``),
        ``iterations``, ``fallbacks``, ``fallback_kinds``, ``max_slack_m``, ``build_time_s``,
        ``final_progress_m`` per MBC, ``route_completed``, ``halted`` (why and when the
        reference stopped the plan and held the train, or None: not a success), ``limits``
        (:func:`chs_ocp.mpc.limits.active_limits`) and ``time_at_<limit>_limit_s`` for each
        of them, with a plan reference ``plan_duration_s`` (with the lead-in, at the
        reference's rate), ``plan_lead_in_s``,
        ``plan_rms_error_m``, ``plan_max_error_m`` (per MBC), ``plan_end_reached_s`` (when
        the phase reached the plan's end, None if never) and ``plan_delay_s`` (that time
        minus the plan's duration). ``success``: the run completed,
        the route too, no body touched a pillar and every dolly stayed within its travel.
    """
    sensor = NoisySensor(controller, NoiseSpec() if noise is None else noise, estimator,
                         guard=estimator is not None and estimator.options.guard,
                         adapt=estimator is not None and estimator.options.adapt)
    period = controller.options.period

    def report(step: int, t: float, t_end: float) -> None:
        if progress is None or not controller.log:
            return
        last = controller.log[-1]
        progress(step, t, t_end, detail=(f"solve {1e3 * last.solve_time_s:6.1f} ms "
                                         f"{last.status[:24]:24s} fallbacks "
                                         f"{controller.fallbacks}"))

    result = run_closed_loop(plant, controller.path, sensor, x0, t_final, dt=period,
                             layout=layout, progress=report)
    result.kind = "mpc"
    if layout is not None:
        clearances = exact_clearances(plant, layout, result.x)
        result.outputs.update({k: v for k, v in clearances.items() if k != "min_clearance"})
    result.outputs.update(_log_outputs(controller, result.t.size))
    metrics = dict(result.metrics)
    if isinstance(controller.reference, PlanReference) and controller.log:
        outputs, tracking = _plan_tracking(controller.reference,
                                           np.array([r.t for r in controller.log]), result,
                                           plant.n_mbc)
        result.outputs.update(outputs)
        metrics.update(tracking)
    metrics.update(controller.statistics())
    if estimator is not None:
        outputs, metrics["estimation"] = estimation_metrics(estimator, plant, result.t)
        result.outputs.update(outputs)
    if sensor.guard is not None:
        metrics["steering_guard"] = sensor.guard.summary()
    if sensor.adapt:
        metrics["adaptation"] = {
            "updates": sum("error" not in a for a in sensor.adaptations),
            "kept": [a for a in sensor.adaptations if "error" in a],
            "last": next((a for a in reversed(sensor.adaptations) if "error" not in a), None)}
    stop = controller.stop_progress
    final = np.array([result.outputs[f"s_{i + 1}"][-1] for i in range(plant.n_mbc)])
    completed = bool(stop is not None and np.all(final >= stop - route_tolerance)
                     and not (sensor.guard is not None and sensor.guard.stopped))
    margin = metrics.get("min_dolly_margin_m")
    limits = active_limits(plant, result, controller.options)
    metrics.update({
        "limits": limits,
        **{f"time_at_{name}_limit_s": entry["time_s"] for name, entry in limits.items()},
        "control_period_s": period,
        "final_progress_m": final.tolist(),
        "route_completed": completed,
        "halted": controller.halted,
        "success": bool(result.success and completed and controller.halted is None
                        and metrics.get("min_clearance_m", 0.0) >= 0.0
                        and (margin is None or margin >= 0.0)),
    })
    result.metrics.update(metrics)
    result.success = metrics["success"]
    if result.message in ("", "completed") and not result.success:
        result.message = _why(metrics)
    result.metadata["controller"] = {
        "structure": str(controller.options.structure),
        "kinematics": {k: list(v) for k, v in vars(controller.kinematics).items()},
    }
    return result


def estimation_metrics(estimator: MovingHorizonEstimator, plant: Model,
                       t: np.ndarray) -> tuple[dict[str, np.ndarray], dict]:
    """The estimate over the run's times ``t`` (K,) as outputs (:func:`run_nmpc`) and its
    summary against the plant's floor: the estimator's :meth:`summary`, ``plant_values``,
    ``final_error`` (estimate minus plant) and ``final_error_in_std``, and the time from which
    every key stayed within three standard deviations of the plant's value
    (``converged_s``; None if never)."""
    history = estimator.history()
    keys = estimator.fit_options.floor_keys
    truth = np.array([getattr(plant.params.terrain, k) for k in keys])
    # the estimate in use at every sample: that of the last window solved by then
    theta = np.tile(estimator.file_values, (t.size, 1))
    std = np.full(theta.shape, np.nan)
    if history["t"].size:
        index = np.searchsorted(history["t"], t, side="right") - 1
        used = index >= 0
        theta[used], std[used] = history["theta"][index[used]], history["std"][index[used]]
    outputs = {}
    for k, key in enumerate(keys):
        outputs[f"floor_{key}"] = theta[:, k]
        outputs[f"floor_{key}_low"] = theta[:, k] - 1.96 * std[:, k]
        outputs[f"floor_{key}_high"] = theta[:, k] + 1.96 * std[:, k]
        outputs[f"plant_{key}"] = np.full(t.size, truth[k])
    summary = estimator.summary()
    final = np.asarray(summary["final"])
    with np.errstate(invalid="ignore"):
        inside = np.all(np.abs(history["theta"] - truth) <= 3.0 * history["std"], axis=1)
    since = None
    if inside.size and inside[-1]:
        outside = np.flatnonzero(~inside)
        since = float(history["t"][outside[-1] + 1 if outside.size else 0])
    summary.update({
        "plant_values": truth.tolist(),
        "final_error": (final - truth).tolist(),
        "final_error_in_std": [None if s is None else float((f - v) / s)
                               for f, v, s in zip(final, truth, summary["final_std"],
                                                  strict=True)],
        "converged_s": since,
    })
    return outputs, summary


def _why(metrics: dict) -> str:
    """A short reason for an unsuccessful run that completed its time."""
    reasons = []
    stopped = (metrics.get("steering_guard") or {}).get("stopped")
    if stopped:
        reasons.append(stopped["message"])
    if metrics.get("halted"):
        reasons.append(f"the NMPC stopped the plan and held the train {metrics['halted']}")
    if not metrics["route_completed"]:
        active = [f"{name.replace('_', ' ')} {entry['time_s']:.0f} s ({entry['signal']})"
                  for name, entry in metrics.get("limits", {}).items()
                  if name != "dolly_end_zone" and entry["time_s"] > 0]
        reasons.append("the route was not completed in time" + (
            f"; limits active: {', '.join(active)}" if active else ""))
    if metrics.get("min_clearance_m", 0.0) < 0.0:
        reasons.append(f"a body touched a pillar (clearance {metrics['min_clearance_m']:.3f} m)")
    margin = metrics.get("min_dolly_margin_m")
    if margin is not None and margin < 0.0:
        reasons.append(f"a dolly left its travel (margin {margin:.3f} m)")
    return "; ".join(reasons)
