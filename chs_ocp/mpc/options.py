"""Options of the NMPC, its solver configurations and the record of one control period.

:class:`MPCOptions` are the typed, validated options of :class:`chs_ocp.mpc.controller.NMPC`;
:func:`solver_options` turns them into a CasADi ``nlpsol`` plugin and its options (IPOPT to
convergence with warm-start settings; ``sqpmethod`` with a QP solver, one iteration for the
real-time iteration); :func:`compile_options` says whether the program's derivative functions
run as compiled C (:func:`chs_ocp.sim.codegen.compiled_nlpsol`: compiled once with the system
C compiler, then loaded from the cache of :mod:`chs_ocp.sim.codegen` in milliseconds);
:func:`accepted` decides whether a solve's result may be applied.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal, Self

import numpy as np
from pydantic import model_validator

from chs_ocp.config.declare import RuleError, choice, declared, integer, option, quantity, table
from chs_ocp.config.params import SPEED_MAX
from chs_ocp.mpc.program import MPCWeights
from chs_ocp.sim.codegen import DEFAULT_FLAGS, find_compiler

__all__ = ["DYNAMIC_HORIZON_MAX", "DYNAMIC_MAX_ITER", "PREDICTION_MAX", "MPCOptions",
           "MPCStructure", "StepRecord", "accepted", "compile_options", "solver_options"]


class MPCStructure(StrEnum):
    """Who optimizes what."""

    CENTRALIZED = "centralized"
    DECENTRALIZED = "decentralized"


PREDICTION_MAX = 120.0
"""Longest prediction, ``horizon * period`` [s] (the kinematics are identified at one
operating point; a longer look ahead only costs time)."""


DYNAMIC_MAX_ITER = 12
"""Default iteration limit of the dynamic prediction's solves: 12 Gauss-Newton iterations of
the main job take at most 0.19 s, within its 0.2 s period (``benchmarks/bench_mpc.py``); the
iterate is applied when it meets every row (:func:`accepted`)."""

DYNAMIC_HORIZON_MAX = 50
"""Longest horizon of the dynamic prediction [periods]: the 3-MBC program has about 150
variables per period (``benchmarks/bench_mpc.py``: 20 periods solve in tens of
milliseconds)."""


@declared
class MPCOptions:
    """Options of :class:`NMPC` (a declaration: a bad value raises a
    :class:`chs_ocp.config.declare.ParameterError` naming ``MPCOptions.<field>``).

    Attributes
    ----------
    period : float
        Control period ``T_s`` [s].
    horizon : int
        Prediction horizon in periods ``K`` (``K T_s`` seconds, at most
        :data:`PREDICTION_MAX`).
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
    structure : MPCStructure
        ``"centralized"`` or ``"decentralized"`` (a string is converted).
    solver : str
        ``"ipopt"``, ``"sqp"`` or ``"fatrop"`` (the stage-wise program of
        :mod:`chs_ocp.mpc.program`; exact Hessian, CasADi's virtual machine).
    qp_solver : str
        QP solver of ``"sqp"`` and of the RTI: ``"osqp"``, ``"qpoases"``, ``"qrqp"``.
    rti : bool
        Real-time iteration: one SQP step per period (sets ``solver`` to ``"sqp"``).
    max_iter : int or None
        Iteration limit of a full solve (None: :meth:`iteration_limit`'s default).
    soft : bool
        Slack-softened dolly and clearance constraints (default); False makes them hard.
    compile : str
        Compiled derivative functions of the program (cached C): ``"auto"`` (when a C
        compiler exists), ``"jit"`` (required: an error without a compiler) or ``"none"``
        (CasADi's virtual machine).
    weights : MPCWeights
        Cost weights.
    design_radius : float
        Turn radius at which the prediction kinematics are identified [m].
    prediction : {"kinematic", "dynamic"}
        Prediction model (:mod:`chs_ocp.mpc.prediction`): the identified kinematics (the
        fast surrogate) or the model file's chain (relaxed formulation, centralized only).
    collocation_degree : int
        Radau collocation points per period of the dynamic prediction.
    traction_limit : float
        Fraction of the floor's maximum thrust ``c A + W tan(phi)`` a track may use in the
        dynamic prediction (a slip limit, :func:`chs_ocp.mpc.prediction.slip_limit`) [-].
    pin_force_max : float or None
        Rating of every pin in the dynamic prediction [N]; None: no pin rows.
    hessian : {"auto", "exact", "gauss-newton"}
        Hessian of the program's Lagrangian (:func:`chs_ocp.mpc.program.build_nlp`).
    """

    period: float = quantity("s", "control period T_s", default=0.2, ge=0.01, le=10.0,
                             usual=(0.05, 1.0))
    horizon: int = integer("prediction horizon K [periods]", default=20, ge=1, le=500)
    speed: float = quantity("m/s", "reference speed along the path", default=0.5, gt=0.0,
                            le=SPEED_MAX, usual=(0.05, 2.0))
    track_speed_max: float = quantity("m/s", "limit of the track speeds |VtR|, |VtL|",
                                      default=1.0, gt=0.0, le=SPEED_MAX, usual=(0.1, 2.0))
    track_accel_max: float = quantity("m/s^2", "rate limit of the track speeds", default=0.5,
                                      gt=0.0, le=10.0, usual=(0.01, 2.0))
    margin: float = quantity("m", "clearance kept from the pillars", default=0.1, ge=0.0,
                             le=5.0, usual=(0.0, 1.0))
    dolly_margin: float | None = quantity("m", "distance kept from the dolly travel limits "
                                               "(default: the end-zone width)", default=None,
                                          ge=0.0, le=10.0, usual=(0.0, 2.0))
    n_planes: int = integer("nearest obstacles per body with a clearance row", default=2,
                            ge=1, le=20)
    obstacle_distance: float = quantity("m", "obstacles farther from the path are ignored",
                                        default=20.0, gt=0.0, le=1000.0, usual=(1.0, 100.0))
    structure: MPCStructure = choice("centralized, or decentralized (one agent per MBC)",
                                     default=MPCStructure.CENTRALIZED)
    solver: Literal["ipopt", "sqp", "fatrop"] = choice(
        "NLP solver (sqp: CasADi's sqpmethod; fatrop: the structure-exploiting interior "
        "point, exact Hessian, CasADi's virtual machine)", default="ipopt")
    qp_solver: Literal["osqp", "qpoases", "qrqp"] = choice("QP solver of sqp and of the RTI",
                                                           default="osqp")
    rti: bool = option("real-time iteration: one SQP step per period", default=False)
    max_iter: int | None = integer("iteration limit of a full solve (default: 50; 12 with "
                                   "the dynamic prediction, so that a solve fits the 0.2 s "
                                   "period)", default=None, ge=1, le=10_000)
    soft: bool = option("slack-softened dolly and clearance constraints", default=True)
    compile: Literal["auto", "jit", "none"] = choice(
        "compiled and cached C of the program's derivatives: auto (if there is a C "
        "compiler), jit (required) or none", default="none")
    weights: MPCWeights = table("cost weights", default_factory=MPCWeights)
    design_radius: float = quantity("m", "turn radius of the kinematics' identification",
                                    default=10.0, ge=0.5, le=1e4, usual=(2.0, 200.0))
    prediction: Literal["kinematic", "dynamic"] = choice(
        "prediction model: kinematic (identified ICR kinematics, the fast surrogate) or "
        "dynamic (the model file's chain)", default="kinematic")
    collocation_degree: int = integer("Radau collocation points per period of the dynamic "
                                      "prediction (1: implicit Euler, L-stable, the fastest)",
                                      default=1, ge=1, le=5)
    traction_limit: float = quantity("-", "fraction of the floor's maximum thrust a track "
                                          "may use (dynamic prediction)", default=0.9,
                                     gt=0.0, lt=1.0, usual=(0.5, 0.98))
    pin_force_max: float | None = quantity("N", "rating of every pin (dynamic prediction; "
                                                "default: no pin rows)", default=None,
                                           gt=0.0, le=1e8, usual=(1e3, 1e6))

    hessian: Literal["auto", "exact", "gauss-newton"] = choice(
        "Hessian of the program: exact, gauss-newton (the cost's: no second derivatives of "
        "the dynamics), or auto (exact for the kinematic, gauss-newton for the dynamic "
        "prediction)", default="auto")

    def iteration_limit(self) -> int:
        """``max_iter``, its default resolved: 50, or :data:`DYNAMIC_MAX_ITER` with the
        dynamic prediction."""
        if self.max_iter is not None:
            return self.max_iter
        return DYNAMIC_MAX_ITER if self.prediction == "dynamic" else 50

    def hessian_approximation(self) -> str:
        """The Hessian used: ``hessian``, with ``"auto"`` resolved."""
        if self.hessian != "auto":
            return self.hessian
        if self.solver == "fatrop":  # it takes no Hessian function of ours
            return "exact"
        return "gauss-newton" if self.prediction == "dynamic" else "exact"

    @model_validator(mode="after")
    def _fatrop(self) -> Self:
        if self.solver == "fatrop" and self.rti:
            raise RuleError(("solver", "rti"), "the real-time iteration is an SQP step: "
                            "solver = 'fatrop' cannot take rti = true")
        if self.solver == "fatrop" and self.hessian == "gauss-newton":
            raise RuleError(("solver", "hessian"), "fatrop computes its own exact Hessian: "
                            "hessian = 'gauss-newton' needs solver = 'ipopt' or 'sqp'")
        return self

    @model_validator(mode="after")
    def _dynamic(self) -> Self:
        if self.prediction != "dynamic":
            return self
        if self.structure is not MPCStructure.CENTRALIZED:
            raise RuleError(("prediction", "structure"),
                            "the dynamic prediction needs structure = 'centralized' (the "
                            "decentralized agents predict with the kinematics)")
        if self.rti or self.solver == "sqp":
            raise RuleError(("prediction", "rti" if self.rti else "solver"),
                            "the dynamic prediction is solved by ipopt or fatrop (a "
                            "Gauss-Newton SQP step with OSQP does not converge on it)")
        if self.horizon > DYNAMIC_HORIZON_MAX:
            raise RuleError(("horizon",),
                            f"horizon = {self.horizon} periods is more than the dynamic "
                            f"prediction can solve within a control period (at most "
                            f"{DYNAMIC_HORIZON_MAX})")
        return self

    @model_validator(mode="after")
    def _prediction(self) -> Self:
        if self.horizon * self.period > PREDICTION_MAX:
            raise RuleError(("horizon", "period"),
                            f"prediction too long: horizon * period = "
                            f"{self.horizon * self.period:g} s > {PREDICTION_MAX:g} s")
        return self

    def __post_init__(self) -> None:
        if self.rti:  # the real-time iteration is an SQP step: say so in the options
            object.__setattr__(self, "solver", "sqp")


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
    """Keyword arguments of :func:`chs_ocp.sim.codegen.compiled_nlpsol` for
    ``MPCOptions.compile = mode``; empty for CasADi's virtual machine.

    ``"none"``: empty. ``"auto"``: empty, with a ``RuntimeWarning``, if there is no C
    compiler. ``"jit"`` without a C compiler raises ``RuntimeError``.
    """
    if mode == "none":
        return {}
    if find_compiler() is None:
        if mode == "jit":
            raise RuntimeError("MPCOptions.compile = 'jit' but no C compiler ($CC, cc, gcc, "
                               "clang) is on PATH")
        warnings.warn("no C compiler on PATH: the NMPC runs in CasADi's virtual machine",
                      RuntimeWarning, stacklevel=3)
        return {}
    return {"flags": DEFAULT_FLAGS}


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
    if options.solver == "fatrop":  # the program's stage-wise layout (program.py)
        return "fatrop", {
            "structure_detection": "auto", "print_time": False, "error_on_fail": False,
            "fatrop": {"print_level": 0, "max_iter": options.iteration_limit(), "tol": 1e-6,
                       "mu_init": 1e-3},
        }
    if options.rti or options.solver == "sqp":
        return "sqpmethod", {
            "qpsol": options.qp_solver, "qpsol_options": quiet_qp,
            "max_iter": 1 if options.rti else options.iteration_limit(),
            "print_header": False, "print_iteration": False, "print_status": False,
            "print_time": False, "error_on_fail": False,
            # the RTI takes one step and needs a convex QP; regularizing every full-SQP
            # iteration makes sqpmethod converge only linearly (max_iter in every period)
            "convexify_strategy": "regularize" if options.rti else "none",
        }
    # Gauss-Newton converges linearly in the dual residual: stop at the accuracy the plan
    # needs (1e-4 in the scaled units) instead of crawling to 1e-6
    gauss_newton = options.hessian_approximation() == "gauss-newton"
    return "ipopt", {
        "print_time": False, "error_on_fail": False,
        "ipopt": {"print_level": 0, "sb": "yes", "max_iter": options.iteration_limit(),
                  "tol": 1e-4 if gauss_newton else 1e-6,
                  "acceptable_tol": 1e-3 if gauss_newton else 1e-4, "acceptable_iter": 3,
                  "warm_start_init_point": "yes", "mu_init": 1e-3,
                  "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
                  "mu_strategy": "adaptive",
                  # the dynamic program's variables and rows are scaled already: MUMPS'
                  # own scaling of its 2600-variable KKT system is 20 % of the solve
                  **({"mumps_scaling": 0, "mumps_permuting_scaling": 0} if gauss_newton
                     else {})},
    }


_RTI_STATUSES = ("Solve_Succeeded", "Maximum_Iterations_Exceeded")
"""Statuses of a real-time iteration that took its one SQP step."""

RTI_TOLERANCE = 0.05
"""Largest violation of a bound or constraint row [m, m/s] accepted after one SQP step (the
nonlinear rows are met to second order by a step from a good warm start; the output of a
failed QP is far off)."""


def accepted(options: MPCOptions, stats: dict, solution: dict, layout) -> bool:
    """Whether a solve's plan may be applied.

    A full solve must have converged, except with the Gauss-Newton Hessian, whose dual
    residual converges only linearly: there a solve stopped at its iteration limit is
    accepted as a real-time iteration is. A real-time iteration stops at its iteration limit
    by design, so its status says little (``sqpmethod`` reports the same status when its QP
    failed): its step is accepted if it is finite and within :data:`RTI_TOLERANCE` of every
    bound and constraint row of the program (``layout``, a :class:`chs_ocp.mpc.program.NlpLayout`).
    """
    if not all(np.all(np.isfinite(solution[k])) for k in ("x", "g", "lam_g")):
        return False
    if not options.rti and bool(stats.get("success", False)):
        return True
    gauss_newton = options.hessian_approximation() == "gauss-newton"
    if not (options.rti or gauss_newton):
        return False
    if stats.get("return_status") not in _RTI_STATUSES:
        return False
    x, g = solution["x"], solution["g"]
    violation = max(np.max(layout.lbx - x, initial=0.0), np.max(x - layout.ubx, initial=0.0),
                    np.max(layout.lbg - g, initial=0.0), np.max(g - layout.ubg, initial=0.0))
    return bool(violation <= RTI_TOLERANCE)
