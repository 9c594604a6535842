"""Options of the NMPC, its solver configurations and the record of one control period.

:class:`MPCOptions` are the typed, validated options of :class:`chs_ocp.mpc.controller.NMPC`;
:func:`solver_options` turns them into a CasADi ``nlpsol`` plugin and its options (IPOPT to
convergence with warm-start settings; ``sqpmethod`` with a QP solver, one iteration for the
real-time iteration); :func:`compile_options` adds JIT compilation with the system C compiler
when one exists; :func:`accepted` decides whether a solve's result may be applied.
"""

from __future__ import annotations

import math
import shutil
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from chs_ocp.mpc.program import MPCWeights

__all__ = ["MPCOptions", "MPCStructure", "StepRecord", "accepted", "compile_options",
           "solver_options"]

class MPCStructure(StrEnum):
    """Who optimizes what."""

    CENTRALIZED = "centralized"
    DECENTRALIZED = "decentralized"


_SOLVERS = ("ipopt", "sqp")
_QP_SOLVERS = ("osqp", "qpoases", "qrqp")
_COMPILE = ("auto", "jit", "none")


@dataclass(frozen=True)
class MPCOptions:
    """Options of :class:`NMPC`.

    Attributes
    ----------
    period : float
        Control period ``T_s`` [s].
    horizon : int
        Prediction horizon in periods ``K`` (``K T_s`` seconds).
    speed : float
        Reference speed along the path [m/s].
    track_speed_max : float
        ``|VtR|, |VtL| <= track_speed_max`` [m/s].
    track_accel_max : float
        Track-speed rate limit [m/s²] (``|u_k - u_k-1| <= a T_s``).
    margin : float
        Clearance kept from the pillars [m].
    dolly_margin : float or None
        Distance kept from the dolly travel limits [m]; default the end-zone width (so the
        dollies stay out of the high-friction end zones).
    n_planes : int
        Nearest obstacles per body and node with a clearance constraint.
    obstacle_distance : float
        Obstacles farther than this from the path are left out altogether [m].
    structure : MPCStructure or str
        ``"centralized"`` or ``"decentralized"``.
    solver : str
        ``"ipopt"`` or ``"sqp"``.
    qp_solver : str
        QP solver of ``"sqp"`` and of the RTI: ``"osqp"``, ``"qpoases"``, ``"qrqp"``.
    rti : bool
        Real-time iteration: one SQP step per period (sets ``solver`` to ``"sqp"``).
    max_iter : int
        Iteration limit of a full solve.
    soft : bool
        Slack-softened dolly and clearance constraints (default); False makes them hard.
    compile : str
        ``"auto"``, ``"jit"`` or ``"none"`` (see the module docstring).
    weights : MPCWeights
        Cost weights.
    design_radius : float
        Turn radius at which the prediction kinematics are identified [m].
    """

    period: float = 0.2
    horizon: int = 20
    speed: float = 0.5
    track_speed_max: float = 1.0
    track_accel_max: float = 0.5
    margin: float = 0.1
    dolly_margin: float | None = None
    n_planes: int = 2
    obstacle_distance: float = 20.0
    structure: MPCStructure | str = MPCStructure.CENTRALIZED
    solver: str = "ipopt"
    qp_solver: str = "osqp"
    rti: bool = False
    max_iter: int = 50
    soft: bool = True
    compile: str = "none"
    weights: MPCWeights = field(default_factory=MPCWeights)
    design_radius: float = 10.0

    def __post_init__(self) -> None:
        for name in ("period", "speed", "track_speed_max", "track_accel_max",
                     "obstacle_distance", "design_radius"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"MPCOptions.{name} must be a finite number > 0, got {value!r}")
        for name in ("margin", "dolly_margin"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int | float)
                                          and math.isfinite(value) and value >= 0):
                raise ValueError(f"MPCOptions.{name} must be a finite number >= 0 [m], "
                                 f"got {value!r}")
        for name in ("horizon", "n_planes", "max_iter"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"MPCOptions.{name} must be an integer >= 1, got {value!r}")
        for name in ("rti", "soft"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"MPCOptions.{name} must be True or False, "
                                 f"got {getattr(self, name)!r}")
        object.__setattr__(self, "structure",
                           MPCStructure(_choice("structure", self.structure,
                                                tuple(MPCStructure))))
        _choice("solver", self.solver, _SOLVERS)
        _choice("qp_solver", self.qp_solver, _QP_SOLVERS)
        _choice("compile", self.compile, _COMPILE)
        if self.rti:  # the real-time iteration is an SQP step: say so in the options
            object.__setattr__(self, "solver", "sqp")
        if not isinstance(self.weights, MPCWeights):
            raise ValueError(f"MPCOptions.weights must be MPCWeights, got {self.weights!r}")


def _choice(name: str, value: object, allowed: Sequence) -> object:
    if value not in allowed:
        raise ValueError(f"MPCOptions.{name} must be one of "
                         f"{', '.join(map(str, allowed))}; got {value!r}")
    return value


@dataclass(frozen=True)
class StepRecord:
    """What happened in one control period.

    Attributes
    ----------
    t : float
        Time [s].
    solve_time_s : float
        Wall time of the solves of the period (all agents: packing, warm start, solver) [s].
    iterations : int
        Solver iterations (summed over agents).
    status : str
        Solver return status: the first failing agent's, else the first agent's.
    fallback : str
        ``""`` (every plan was applied), ``"shifted_plan"`` or ``"stop"`` (some agent's
        fallback; ``"stop"`` if any agent stopped).
    max_slack : float
        Largest constraint slack of the plans accepted in the period [m].
    step_time_s : float
        Wall time of the whole period's work: reference, separating lines, solves [s].
    """

    t: float
    solve_time_s: float
    iterations: int
    status: str
    fallback: str
    max_slack: float
    step_time_s: float = math.nan


def compile_options(mode: str) -> dict:
    """nlpsol options that JIT-compile the program's functions (empty if not compiling)."""
    if mode == "none":
        return {}
    compiler = next((c for c in ("cc", "gcc", "clang") if shutil.which(c)), None)
    if compiler is None:
        if mode == "jit":
            raise RuntimeError("MPCOptions.compile = 'jit' but no C compiler (cc, gcc, clang) "
                               "is on PATH")
        warnings.warn("no C compiler on PATH: the NMPC runs in CasADi's virtual machine",
                      RuntimeWarning, stacklevel=3)
        return {}
    return {"jit": True, "compiler": "shell",
            "jit_options": {"compiler": compiler, "flags": ["-O1"], "verbose": False},
            "jit_name": "chs_ocp_nmpc", "jit_temp_suffix": True}


def solver_options(options: MPCOptions) -> tuple[str, dict]:
    # OSQP: the real-time iteration's QP is one step of an iteration that continues next
    # period, so 1e-4 suffices (and halves its time); a full SQP solve wants 1e-6 and polish.
    tol = 1e-4 if options.rti else 1e-6
    quiet_qp = {"osqp": {"osqp": {"verbose": False, "eps_abs": tol, "eps_rel": tol,
                                  "max_iter": 4000, "polish": not options.rti},
                         "error_on_fail": False},
                "qpoases": {"printLevel": "none", "error_on_fail": False, "sparse": True},
                "qrqp": {"print_iter": False, "print_header": False, "print_info": False,
                         "error_on_fail": False}}[options.qp_solver]
    if options.rti or options.solver == "sqp":
        return "sqpmethod", {
            "qpsol": options.qp_solver, "qpsol_options": quiet_qp,
            "max_iter": 1 if options.rti else options.max_iter,
            "print_header": False, "print_iteration": False, "print_status": False,
            "print_time": False, "error_on_fail": False,
            # the RTI takes one step and needs a convex QP; regularizing every full-SQP
            # iteration makes sqpmethod converge only linearly (max_iter in every period)
            "convexify_strategy": "regularize" if options.rti else "none",
        }
    return "ipopt", {
        "print_time": False, "error_on_fail": False,
        "ipopt": {"print_level": 0, "sb": "yes", "max_iter": options.max_iter, "tol": 1e-6,
                  "acceptable_tol": 1e-4, "acceptable_iter": 3,
                  "warm_start_init_point": "yes", "mu_init": 1e-3,
                  "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
                  "mu_strategy": "adaptive"},
    }


_RTI_STATUSES = ("Solve_Succeeded", "Maximum_Iterations_Exceeded")
"""Statuses of a real-time iteration that took its one SQP step."""

RTI_TOLERANCE = 0.05
"""Largest violation of a bound or constraint row [m, m/s] accepted after one SQP step (the
nonlinear rows are met to second order by a step from a good warm start; the output of a
failed QP is far off)."""


def accepted(options: MPCOptions, stats: dict, solution: dict, layout) -> bool:
    """Whether a solve's plan may be applied.

    A full solve must have converged. A real-time iteration stops at its iteration limit by
    design, so its status says little (``sqpmethod`` reports the same status when its QP
    failed): its step is accepted if it is finite and within :data:`RTI_TOLERANCE` of every
    bound and constraint row of the program (``layout``, a :class:`chs_ocp.mpc.program.NlpLayout`).
    """
    if not all(np.all(np.isfinite(solution[k])) for k in ("x", "g", "lam_g")):
        return False
    if not options.rti:
        return bool(stats.get("success", False))
    if stats.get("return_status") not in _RTI_STATUSES:
        return False
    x, g = solution["x"], solution["g"]
    violation = max(np.max(layout.lbx - x, initial=0.0), np.max(x - layout.ubx, initial=0.0),
                    np.max(layout.lbg - g, initial=0.0), np.max(g - layout.ubg, initial=0.0))
    return bool(violation <= RTI_TOLERANCE)
