"""The trajectory-optimization problem of a scenario and its warm start.

:func:`build_problem` builds the ``[ocp]`` problem (straight run, turn or tracking) on the
scenario's train and path, and its warm start: a simulation of the pure-pursuit follower
(:mod:`chs_ocp.control.guidance`) along the path, or with ``warm_start = "nmpc"`` of the
closed-loop NMPC (:mod:`chs_ocp.mpc.controller`, at ``speed``, designed for the path's tightest
turn), cut when every MBC has passed ``s_exit`` (turn). Used by the ``ocp`` run
(:mod:`chs_ocp.runs.ocp`) and by the maneuver planner (:mod:`chs_ocp.runs.plan`).
"""

from __future__ import annotations

import dataclasses

import annotated_types
import numpy as np

from chs_ocp.config.declare import fields_of
from chs_ocp.control.guidance import PurePursuit, PursuitOptions
from chs_ocp.control.pathfollow import track
from chs_ocp.mpc.closedloop import run_nmpc
from chs_ocp.mpc.controller import NMPC
from chs_ocp.mpc.options import MPCOptions
from chs_ocp.ocp.options import OcpOptions
from chs_ocp.ocp.problem import OCP, Guess, TrackLimits
from chs_ocp.ocp.problems import straight_run_problem, tracking_problem, turn_problem
from chs_ocp.physics.model import Model, load_model
from chs_ocp.runs.scenario import Scenario
from chs_ocp.sim.results import Result
from chs_ocp.sim.simulate import simulate

__all__ = ["build_problem", "ocp_spec", "optimizer_model", "warm_start_period"]


def ocp_spec(scenario: Scenario) -> OcpOptions:
    """The scenario's ``[ocp]`` table (validated when the scenario was loaded).

    Raises
    ------
    ScenarioError
        The scenario has no ``[ocp]`` table.
    """
    if scenario.ocp is None:
        raise scenario.error("ocp", "run = 'ocp' needs an [ocp] table")
    return scenario.ocp


def optimizer_model(scenario: Scenario, spec: OcpOptions,
                    nominal: Model | None = None) -> Model:
    """The optimizer's model: the scenario's with ``optimizer_overrides`` applied over its own.

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    spec : OcpOptions
        Its ``[ocp]`` table.
    nominal : Model, optional
        The scenario's model if already loaded (returned when there are no overrides).

    Raises
    ------
    chs_ocp.config.model_file.ModelFileError
        An invalid override, naming it.
    """
    if not spec.optimizer_overrides:
        return scenario.load_model() if nominal is None else nominal
    return load_model(scenario.model_file,
                      overrides={**scenario.model_overrides, **spec.optimizer_overrides})


def build_problem(scenario: Scenario, model: Model, spec: OcpOptions,
                  warm: Guess | None = None) -> tuple[OCP, Guess | None]:
    """The OCP of the scenario (with the table's ``dolly_friction``, checked before the warm
    start) and its warm start (None for the straight run); ``warm``, if given, is the warm
    start (no simulation is run for one)."""
    limits = TrackLimits(spec.track_speed_max, spec.track_accel_max)
    friction = {"dolly_friction": spec.dolly_friction, "complementarity": spec.complementarity}
    if spec.problem == "straight_run":
        return dataclasses.replace(straight_run_problem(model, spec.distance, limits),
                                   **friction), None
    path = scenario.path
    if path is None:
        raise scenario.error("path", f"problem = {spec.problem!r} needs a [path] table")
    x0 = scenario.initial.state(model, path)
    u0 = np.repeat(x0[3 : 6 * model.n_mbc : 6], 2)  # track speeds = body speeds (no slip)
    if spec.problem == "turn":
        if scenario.mine is None:
            raise scenario.error("mine", "problem = 'turn' needs a [mine] table")
        s_exit = spec.s_exit if spec.s_exit is not None else _end_of_turn(path)
        problem = turn_problem(model, scenario.mine, path, x0, u0, limits, s_exit,
                               spec.margin, spec.lateral_tol, spec.heading_tol_deg,
                               dolly_margin=spec.dolly_margin)
        horizon = _pursuit_horizon(model, path, x0, s_exit, spec.speed)
    else:
        problem = tracking_problem(model, path, x0, u0, limits, spec.speed, spec.duration,
                                   spec.intervals, dolly_margin=spec.dolly_margin)
        horizon = spec.duration
    problem = dataclasses.replace(problem, **friction)
    if warm is not None:
        return problem, warm
    dt = min(0.25, horizon / spec.intervals)
    if spec.warm_start == "nmpc":
        guess = _nmpc_warm_start(scenario, model, spec, x0, horizon, dt)
        if spec.problem == "turn" and guess.success:
            guess = _until_past(guess, model, path, s_exit)
    else:
        follower = PurePursuit(model, path, PursuitOptions(
            speed=spec.speed, lookahead=spec.lookahead, max_track_speed=spec.track_speed_max))
        guess = simulate(model, x0, follower, horizon, dt=dt)
    if guess.stats.get("stop_reason") == "interrupted":
        raise KeyboardInterrupt  # Ctrl-C during the warm start: not a cold start
    if not guess.success or guess.t[-1] < 0.5 * horizon:  # no usable warm start
        return problem, None
    return problem, Guess.from_result(guess)


def warm_start_period(dt: float) -> float:
    """Control period of the NMPC warm start [s]: ``dt``, but no less than the least
    ``MPCOptions.period`` that its declaration allows (a fine OCP grid has a smaller ``dt``;
    the guess is interpolated onto the grid anyway)."""
    bounds = fields_of(MPCOptions)["period"].metadata
    least = max((float(b.ge) for b in bounds if isinstance(b, annotated_types.Ge)), default=0.0)
    return max(dt, least)


def _nmpc_warm_start(scenario: Scenario, model: Model, spec: OcpOptions, x0: np.ndarray,
                     horizon: float, dt: float) -> Result:
    """The closed-loop NMPC along the path at ``speed`` (not stopping), sampled every
    :func:`warm_start_period` of ``dt``, with a 4 s prediction."""
    path = scenario.path
    radius = 1.0 / max(float(np.max(np.abs(path.point(path.grid)[3]))), 1e-6)
    period = warm_start_period(dt)
    options = MPCOptions(period=period, horizon=max(1, round(4.0 / period)), speed=spec.speed,
                         track_speed_max=spec.track_speed_max,
                         track_accel_max=spec.track_accel_max, margin=spec.margin,
                         dolly_margin=spec.dolly_margin or None,
                         design_radius=min(radius, 50.0))
    controller = NMPC(model, path, scenario.mine, options,
                      stop_progress=np.full(model.n_mbc, np.inf))
    result = run_nmpc(model, controller, x0, horizon, scenario.mine)
    m = result.metrics  # the route never "completes" (no stop): usable if it stayed clear
    result.success = (result.stats["stop_reason"] == "completed"
                      and m.get("min_clearance_m", 0.0) >= 0.0
                      and (m["min_dolly_margin_m"] is None or m["min_dolly_margin_m"] >= 0.0))
    return result


def _until_past(result: Result, model: Model, path, s_exit: float) -> Result:
    """``result`` cut at the first sample with every MBC 1 m past ``s_exit``."""
    past = np.all(track(model, path, result.x).s > s_exit + 1.0, axis=1)
    if not past.any():
        return result
    k = int(np.argmax(past)) + 1
    return Result(result.t[:k], result.x[:k], result.u[:k], result.state_names,
                  result.input_names)


def _end_of_turn(path) -> float:
    """Arc length where the path's curvature returns to zero after its turn [m]."""
    s = path.grid
    kappa = np.abs(path.point(s)[3])
    turning = np.flatnonzero(kappa > 1e-9)
    return float(s[turning[-1]]) if turning.size else float(path.length)


def _pursuit_horizon(model: Model, path, x0, s_exit: float, speed: float) -> float:
    """Time for the pure-pursuit follower to bring the last MBC past ``s_exit`` [s]."""
    j = model.n_mbc - 1
    s_last = float(path.project(x0[6 * j], x0[6 * j + 1]).s)
    return max(s_exit - s_last, 1.0) / speed + 5.0
