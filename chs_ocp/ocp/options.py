"""The ``[ocp]`` table of a scenario file, declared: which trajectory optimization, and how.

Schema of ``[ocp]`` (SI units; every key optional unless marked; the defaults are shown)::

    [ocp]
    problem = "turn"            # required: "turn" | "straight_run" | "tracking"
    transcription = "collocation"   # or "multiple_shooting"
    intervals = 60              # control intervals
    degree = 3                  # collocation: polynomial degree
    implicit = false            # collocation: the chain's free-body equations as constraints
                                # (DAE form, chs_ocp.ocp.transcription; much cheaper for trains)
    dolly_friction = "model"    # DAE form: or "complementarity" (the dollies' Coulomb law as
                                # complementarity constraints, chs_ocp.ocp.coulomb; relaxed)
    complementarity = 1e-3      # its relaxation (scaled)
    substeps = 20               # multiple shooting: integrator steps per interval
    integrator = "rk"           # multiple shooting: "rk" | "collocation"
    solver = "ipopt"            # or "fatrop"
    hessian = "exact"           # IPOPT: or "limited-memory" (L-BFGS;
                                # chs_ocp.ocp.solver.SolverOptions)
    warm_start = "pursuit"      # turn, tracking: or "nmpc" (the closed-loop NMPC at `speed`,
                                # chs_ocp.mpc.controller: keeps the dollies and bodies within
                                # limits); turn: or "continuation" (solved first in openings
                                # of continuation_from_width, then in layouts stepping to the
                                # scenario's, each from the last: chs_ocp.runs.plan)
    continuation_from_width = 10.0  # [m]
    continuation_steps = 3
    max_iter = 1000
    tol = 1e-6                  # IPOPT's convergence tolerance (its scaled NLP error)
    track_speed_max = 1.0       # [m/s]
    track_accel_max = 0.5       # [m/s^2]
    margin = 0.1                # turn: clearance to the pillar ribs [m]
    dolly_margin = 0.0          # distance of the dollies from their travel limits [m]
    s_exit = 75.0               # turn: start of the exit straight [m] (default: end of turn)
    lateral_tol = 0.5           # turn: final lateral offset [m]
    heading_tol_deg = 5.0       # turn: final heading error [deg]
    speed = 0.5                 # turn: warm-start pure-pursuit speed; tracking: the speed
    distance = 20.0             # straight_run: distance [m]
    duration = 60.0             # tracking: final time [s]
    lookahead = 4.0             # warm start: pure-pursuit lookahead [m]
    resimulate = true           # replay the optimal track speeds on the scenario's model
    [ocp.optimizer_overrides]   # model overrides of the optimizer's model only (dotted keys,
                                # quoted or as nested tables, as [model_overrides])
    "smoothing.dolly_velocity" = 0.1

The grid of the transcription (``intervals * degree`` collocation points, or ``intervals *
substeps`` integrator steps) holds at most :data:`MAX_GRID` points, which keeps the program
within memory and time.
"""

from __future__ import annotations

from typing import Literal, Self

from pydantic import model_validator

from chs_ocp.config.declare import RuleError, choice, declared, integer, option, quantity, table
from chs_ocp.config.model_file import Overrides
from chs_ocp.config.params import SPEED_MAX
from chs_ocp.ocp.transcription import DirectCollocation, MultipleShooting, Transcription

__all__ = ["MAX_GRID", "OcpOptions"]

MAX_GRID = 10_000
"""Most points of a transcription's grid: ``intervals * degree`` (collocation) or ``intervals *
substeps`` (multiple shooting)."""



@declared
class OcpOptions:
    """``[ocp]``: the problem, its transcription and solver, limits and tolerances (keys and
    defaults in the module docstring).

    Attributes
    ----------
    problem : {"turn", "straight_run", "tracking"}
        The standard problem (:mod:`chs_ocp.ocp.problems`).
    transcription : {"collocation", "multiple_shooting"}
        The transcription (:meth:`transcription_method`).
    intervals : int
        Control intervals.
    degree : int
        Collocation polynomial degree.
    implicit : bool
        Collocation of the DAE form (the free-body equations as constraints).
    dolly_friction : {"model", "complementarity"}
        The dollies' friction in the DAE form (:class:`chs_ocp.ocp.statement.OCP`).
    complementarity : float
        Relaxation of the complementarity products (:mod:`chs_ocp.ocp.coulomb`).
    substeps : int
        Multiple shooting: integrator steps per interval.
    integrator : {"rk", "collocation"}
        Multiple shooting: the integrator.
    solver : {"ipopt", "fatrop"}
        NLP solver.
    hessian : {"exact", "limited-memory"}
        IPOPT's Hessian.
    warm_start : {"pursuit", "nmpc", "continuation"}
        Warm start of the turn and tracking problems; ``"continuation"`` (turn only): the
        turn solved in openings of ``continuation_from_width`` without corner cuts (NMPC warm
        start), then in ``continuation_steps`` layouts stepping to the scenario's, each
        warm-started from the last and accepted by its re-simulation
        (:func:`chs_ocp.runs.plan.plan_by_continuation`).
    continuation_from_width : float
        Openings where the continuation starts [m].
    continuation_steps : int
        Layouts after the first, the last the scenario's.
    max_iter : int
        Iteration limit.
    tol : float
        Convergence tolerance of the solver (IPOPT: the scaled NLP error; the constraint
        violation must also be below IPOPT's ``constr_viol_tol``, 1e-4).
    track_speed_max : float
        Track-speed limit [m/s].
    track_accel_max : float
        Track-acceleration limit [m/s^2].
    margin : float
        Turn: clearance to the pillar ribs [m].
    dolly_margin : float
        Distance of the dollies from their travel limits [m].
    s_exit : float or None
        Turn: start of the exit straight [m] (None: the end of the turn).
    lateral_tol : float
        Turn: final lateral offset [m].
    heading_tol_deg : float
        Turn: final heading error [deg].
    speed : float
        Turn: warm-start pure-pursuit speed; tracking: the speed [m/s].
    distance : float
        Straight run: distance [m].
    duration : float
        Tracking: final time [s].
    lookahead : float
        Warm start: pure-pursuit lookahead [m].
    resimulate : bool
        Replay the optimal track speeds on the scenario's model.
    optimizer_overrides : dict
        Dotted model keys of the optimizer's model only (nested tables are flattened).
    """

    problem: Literal["turn", "straight_run", "tracking"] = choice("the standard problem")
    transcription: Literal["collocation", "multiple_shooting"] = choice(
        "transcription of the dynamics", default="collocation")
    intervals: int = integer("control intervals", default=60, ge=1, le=2000)
    degree: int = integer("collocation: polynomial degree", default=3, ge=1, le=9)
    implicit: bool = option("collocation: the chain's free-body equations as constraints "
                            "(DAE form)", default=False)
    dolly_friction: Literal["model", "complementarity"] = choice(
        "collocation of the DAE form: the dollies' friction of the model, or the Coulomb law "
        "as complementarity constraints (relaxed models)", default="model")
    complementarity: float = quantity("-", "relaxation of the complementarity products (scaled)",
                                      default=1e-3, gt=0.0, le=1.0, usual=(1e-8, 1e-1))
    substeps: int = integer("multiple shooting: integrator steps per interval", default=20,
                            ge=1, le=1000)
    integrator: Literal["rk", "collocation"] = choice("multiple shooting: the integrator",
                                                      default="rk")
    solver: Literal["ipopt", "fatrop"] = choice("NLP solver", default="ipopt")
    hessian: Literal["exact", "limited-memory"] = choice(
        "IPOPT's Hessian: exact, or limited-memory (L-BFGS)", default="exact")
    warm_start: Literal["pursuit", "nmpc", "continuation"] = choice(
        "turn, tracking: warm start by pure pursuit or by the closed-loop NMPC; turn: or by "
        "continuation from wide openings", default="pursuit")
    continuation_from_width: float = quantity(
        "m", "continuation: the openings it starts in (no corner cuts)", default=10.0,
        gt=0.0, le=100.0, usual=(4.0, 30.0))
    continuation_steps: int = integer("continuation: layouts after the first, the last the "
                                      "scenario's", default=3, ge=1, le=50)
    max_iter: int = integer("iteration limit of the solver", default=1000, ge=1, le=100_000)
    tol: float = quantity("-", "convergence tolerance of the solver (IPOPT: scaled NLP error)",
                          default=1e-6, gt=0.0, le=1.0, usual=(1e-10, 1e-2))
    track_speed_max: float = quantity("m/s", "limit of the track speeds", default=1.0, gt=0.0,
                                      le=SPEED_MAX, usual=(0.1, 2.0))
    track_accel_max: float = quantity("m/s^2", "limit of the track accelerations",
                                      default=0.5, gt=0.0, le=10.0, usual=(0.01, 2.0))
    margin: float = quantity("m", "turn: clearance to the pillar ribs", default=0.1, ge=0.0,
                             le=5.0, usual=(0.0, 1.0))
    dolly_margin: float = quantity("m", "distance of the dollies from their travel limits",
                                   default=0.0, ge=0.0, le=10.0, usual=(0.0, 2.0))
    s_exit: float | None = quantity("m", "turn: start of the exit straight (default: the end "
                                         "of the turn)", default=None, gt=0.0, le=1e4)
    lateral_tol: float = quantity("m", "turn: final lateral offset", default=0.5, gt=0.0,
                                  le=50.0, usual=(0.01, 2.0))
    heading_tol_deg: float = quantity("deg", "turn: final heading error", default=5.0, gt=0.0,
                                      le=180.0, usual=(0.1, 30.0))
    speed: float = quantity("m/s", "turn: warm-start pure-pursuit speed; tracking: the speed",
                            default=0.5, gt=0.0, le=SPEED_MAX, usual=(0.05, 2.0))
    distance: float = quantity("m", "straight_run: distance", default=20.0, gt=0.0, le=5000.0,
                               usual=(1.0, 1000.0))
    duration: float = quantity("s", "tracking: final time", default=60.0, gt=0.0, le=3600.0,
                               usual=(1.0, 1000.0))
    lookahead: float = quantity("m", "warm start: pure-pursuit lookahead", default=4.0,
                                gt=0.0, le=100.0, usual=(0.5, 20.0))
    resimulate: bool = option("replay the optimal track speeds on the scenario's model",
                              default=True)
    optimizer_overrides: Overrides = table(
        "dotted model keys of the optimizer's model only (nested tables are flattened)",
        default_factory=dict)

    @model_validator(mode="after")
    def _complementarity(self) -> Self:
        if self.dolly_friction == "complementarity" and not (
                self.transcription == "collocation" and self.implicit):
            raise RuleError(("dolly_friction", "implicit"),
                            "dolly_friction = 'complementarity' needs transcription = "
                            "'collocation' with implicit = true (the DAE form)")
        return self

    @model_validator(mode="after")
    def _continuation(self) -> Self:
        if self.warm_start == "continuation" and self.problem != "turn":
            raise RuleError(("warm_start", "problem"), "warm_start = 'continuation' steps the "
                            "openings of a turn: it needs problem = 'turn'")
        return self

    @model_validator(mode="after")
    def _grid(self) -> Self:
        collocation = self.transcription == "collocation"
        per_interval = self.degree if collocation else self.substeps
        if self.intervals * per_interval > MAX_GRID:
            name = "degree" if collocation else "substeps"
            raise RuleError(("intervals", name),
                            f"grid too large: intervals * {name} = "
                            f"{self.intervals * per_interval} > {MAX_GRID} points")
        return self

    def transcription_method(self) -> Transcription:
        """The transcription strategy of the table."""
        if self.transcription == "collocation":
            return DirectCollocation(intervals=self.intervals, degree=self.degree,
                                     implicit=self.implicit)
        return MultipleShooting(intervals=self.intervals, substeps=self.substeps,
                                integrator=self.integrator)
