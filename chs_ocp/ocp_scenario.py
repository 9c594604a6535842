"""Trajectory optimization from a scenario file: the ``[ocp]`` table and ``run_ocp``.

Schema of ``[ocp]`` (SI units; every key optional unless marked)::

    [ocp]
    problem = "turn"            # required: "turn" | "straight_run" | "tracking"
    transcription = "collocation"   # or "multiple_shooting"
    intervals = 60              # control intervals
    degree = 3                  # collocation: polynomial degree
    substeps = 20               # multiple shooting: integrator steps per interval
    integrator = "rk"           # multiple shooting: "rk" | "collocation"
    solver = "ipopt"            # or "fatrop"
    max_iter = 1000
    track_speed_max = 1.0       # [m/s]
    track_accel_max = 0.5       # [m/s^2]
    margin = 0.1                # turn: clearance to the pillar ribs [m]
    s_exit = 75.0               # turn: start of the exit straight [m] (default: end of turn)
    lateral_tol = 0.5           # turn: final lateral offset [m]
    heading_tol_deg = 5.0       # turn: final heading error [deg]
    speed = 0.5                 # turn: warm-start pure-pursuit speed; tracking: the speed
    distance = 20.0             # straight_run: distance [m]
    duration = 60.0             # tracking: final time [s]

The turn and tracking problems need a ``[path]`` (and the turn a ``[mine]``); the train starts
as ``[initial]`` places it. The turn and tracking problems are warm-started from a simulation
of the pure-pursuit follower (:mod:`chs_ocp.guidance`) along the path.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from chs_ocp.guidance import PurePursuit, PursuitOptions
from chs_ocp.model import Model
from chs_ocp.ocp import OCP, Guess, SolverOptions, TrackLimits, solve
from chs_ocp.ocp_problems import straight_run_problem, tracking_problem, turn_problem
from chs_ocp.results import Result
from chs_ocp.scenario import Scenario
from chs_ocp.simulate import simulate
from chs_ocp.transcription import DirectCollocation, MultipleShooting, Transcription

_DEFAULTS: dict[str, Any] = {
    "problem": None, "transcription": "collocation", "intervals": 60, "degree": 3,
    "substeps": 20, "integrator": "rk", "solver": "ipopt", "max_iter": 1000,
    "track_speed_max": 1.0, "track_accel_max": 0.5, "margin": 0.1, "s_exit": None,
    "lateral_tol": 0.5, "heading_tol_deg": 5.0, "speed": 0.5, "distance": 20.0,
    "duration": 60.0,
}
_CHOICES = {"problem": ("turn", "straight_run", "tracking"),
            "transcription": ("collocation", "multiple_shooting"),
            "integrator": ("rk", "collocation"), "solver": ("ipopt", "fatrop")}
_INTEGERS = ("intervals", "degree", "substeps", "max_iter")


@dataclass(frozen=True)
class OcpSpec:
    """The validated ``[ocp]`` table (see the module docstring for the keys)."""

    values: Mapping[str, Any]

    def __getattr__(self, name: str) -> Any:
        if name == "values":  # not yet set (copy, pickle): no recursion
            raise AttributeError(name)
        try:
            return self.values[name]
        except KeyError:
            raise AttributeError(name) from None

    def transcription_method(self) -> Transcription:
        """The transcription strategy of the table."""
        if self.transcription == "collocation":
            return DirectCollocation(intervals=self.intervals, degree=self.degree)
        return MultipleShooting(intervals=self.intervals, substeps=self.substeps,
                                integrator=self.integrator)


def ocp_spec(scenario: Scenario) -> OcpSpec:
    """Validate the scenario's ``[ocp]`` table.

    Raises
    ------
    ScenarioError
        Missing table or ``problem``, unknown keys, wrong types or values, naming the key.
    """
    raw = scenario.ocp
    if raw is None:
        raise scenario.error("ocp", "run = 'ocp' needs an [ocp] table")
    unknown = sorted(set(raw) - set(_DEFAULTS))
    if unknown:
        raise scenario.error(f"ocp.{unknown[0]}", f"unknown key (known: {sorted(_DEFAULTS)})")
    values = {**_DEFAULTS, **raw}
    if values["problem"] is None:
        raise scenario.error("ocp.problem", f"missing (one of {_CHOICES['problem']})")
    for key, choices in _CHOICES.items():
        if values[key] not in choices:
            raise scenario.error(f"ocp.{key}", f"must be one of {choices}, got {values[key]!r}")
    for key, value in values.items():
        if key in _CHOICES or (key == "s_exit" and value is None):
            continue
        numeric = isinstance(value, int | float) and not isinstance(value, bool)
        if not numeric or not math.isfinite(value) or value < 0 or (value == 0 and key != "margin"):
            raise scenario.error(f"ocp.{key}", f"must be a positive number, got {value!r}")
        if key in _INTEGERS and not isinstance(value, int):
            raise scenario.error(f"ocp.{key}", f"must be an integer, got {value!r}")
    return OcpSpec(values)


def build_problem(scenario: Scenario, model: Model, spec: OcpSpec) -> tuple[OCP, Guess | None]:
    """The OCP of the scenario and its warm start (None for the straight run)."""
    limits = TrackLimits(spec.track_speed_max, spec.track_accel_max)
    if spec.problem == "straight_run":
        return straight_run_problem(model, spec.distance, limits), None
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
                               spec.margin, spec.lateral_tol, spec.heading_tol_deg)
        horizon = _pursuit_horizon(model, path, x0, s_exit, spec.speed)
    else:
        problem = tracking_problem(model, path, x0, u0, limits, spec.speed, spec.duration,
                                   spec.intervals)
        horizon = spec.duration
    follower = PurePursuit(model, path, PursuitOptions(speed=spec.speed,
                                                       max_track_speed=spec.track_speed_max))
    guess = simulate(model, x0, follower, horizon, dt=min(0.25, horizon / spec.intervals))
    if not guess.success or guess.t[-1] < 0.5 * horizon:  # no usable warm start
        return problem, None
    return problem, Guess.from_result(guess)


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


def run_ocp(scenario: Scenario, out_dir: str | os.PathLike | None = None,
            progress: Callable[..., None] | None = None) -> Result:
    """Solve the scenario's trajectory-optimization problem.

    Parameters
    ----------
    scenario : Scenario
        With ``run = "ocp"`` (or used by ``chs-ocp optimize``) and an ``[ocp]`` table.
    out_dir : str or os.PathLike, optional
        Where the caller writes the result (``runs.run_scenario`` saves, plots and animates
        it); accepted for the runner protocol, nothing is written here.
    progress : callable, optional
        ``progress(text)`` is told the stages (warm start, solve).

    Returns
    -------
    Result
        Kind ``"ocp"`` (see :func:`chs_ocp.ocp.solve`), with the ``[ocp]`` table in
        ``metadata["ocp"]``; ``success`` False (with the violated constraints in
        ``message``) when the solver fails.
    """
    del out_dir
    spec = ocp_spec(scenario)
    model = scenario.load_model()
    say = progress or (lambda *args, **kwargs: None)
    say(f"ocp: building {spec.problem} (warm start by pure pursuit)")
    try:
        problem, guess = build_problem(scenario, model, spec)
    except ValueError as exc:  # e.g. an initial state beyond the track limits
        raise scenario.error("initial", str(exc)) from exc
    say(f"ocp: solving with {spec.solver}, {spec.transcription}, {spec.intervals} intervals")
    result = solve(problem, spec.transcription_method(),
                   SolverOptions(solver=spec.solver, max_iter=spec.max_iter), guess)
    result.metadata["ocp"] = dict(spec.values)
    result.metadata["model_file"] = str(scenario.model_file)
    say(f"ocp: {result.message} (T = {result.metrics['final_time_s']:.2f} s, "
        f"{result.stats['iterations']} iterations, {result.stats['solve_time_s']:.1f} s)")
    return result
