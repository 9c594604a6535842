"""The trajectory-optimization problem of the train, stated in continuous time.

The problem is stated on ``[0, T]``, apart from its transcription and solution
(:mod:`chs_ocp.ocp.solver`):

- state: the model state ``x`` (6N) augmented with the track speeds ``V_t`` (2N), so that the
  control is the track acceleration ``a = dV_t/dt`` (2N) and both the track-speed and the
  track-acceleration limits are simple bounds; ``u = V_t`` is the model input;
- dynamics ``dx/dt = f(x, V_t)`` (the model) and ``dV_t/dt = a``, as an explicit ODE
  (:meth:`OCP.augmented_dynamics`) or as the chain's free-body equations
  (:meth:`OCP.augmented_dae`);
- objective ``w_T T + int (w_a |a|^2 + path terms) dt`` (:class:`Objective`);
- bounds ``|V_t| <= v_max``, ``|a| <= a_max`` (:class:`TrackLimits`); the pig reach
  (:data:`MAX_REACH`) and hard dolly travel limits at every node;
- named path constraints ``lower <= g(x, V_t) <= upper`` at every node (e.g. clearance to the
  pillars) and named terminal constraints on ``x(T)`` (:class:`Constraint`);
- fixed or free final time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from chs_ocp.config.declare import declared, quantity
from chs_ocp.config.params import SPEED_MAX
from chs_ocp.ocp.transcription import SemiExplicitDAE
from chs_ocp.physics.free_body import free_body_dae, residual_rows
from chs_ocp.physics.model import Model

__all__ = ["MAX_REACH", "OCP", "Constraint", "Objective", "TrackLimits"]

#: Largest lateral offset of a pin in its dolly's frame, as a fraction of the pig length, at
#: every node (the loop closure has no solution at 1).
MAX_REACH = 0.99


@declared
class TrackLimits:
    """Actuator limits of every track.

    Attributes
    ----------
    speed : float
        ``|V_t| <= speed`` [m/s].
    acceleration : float
        ``|dV_t/dt| <= acceleration`` [m/s^2].
    """

    speed: float = quantity("m/s", "limit of the track speeds", default=1.0, gt=0.0,
                            le=SPEED_MAX)
    acceleration: float = quantity("m/s^2", "limit of the track accelerations", default=0.5,
                                   gt=0.0, le=10.0)


@dataclass(frozen=True)
class Constraint:
    """A named constraint ``lower <= g <= upper`` on the state (and track speeds).

    Attributes
    ----------
    name : str
        Name used in reports (e.g. ``"clearance"``, ``"final X_3"``).
    function : casadi.Function
        ``g = function(x, u)`` with ``x`` (6N) and ``u = V_t`` (2N); vector valued.
    lower, upper : float or array_like
        Bounds (``-inf``/``inf`` for one-sided).
    """

    name: str
    function: ca.Function
    lower: float | Sequence[float] = -math.inf
    upper: float | Sequence[float] = math.inf


@dataclass(frozen=True)
class Objective:
    """Weights of the objective ``w_T T + int w_a |a|^2 dt + sum of terms``.

    Attributes
    ----------
    time : float
        Weight of the final time [1/s] (only with a free final time).
    acceleration : float
        Weight of the squared track accelerations [s^3/m^2] (regularization).
    terms : tuple of (casadi.Function, numpy.ndarray or None)
        Extra integrands, integrated over time by the trapezoidal rule on the grid: ``l(x, u)``
        or, with data, ``l(x, u, p_k)`` where column ``k`` of the data array (shape
        ``(n_p, intervals + 1)``) is the parameter at node ``k`` (e.g. a reference point of a
        path-tracking problem).
    """

    time: float = 1.0
    acceleration: float = 1e-2
    terms: tuple[tuple[ca.Function, np.ndarray | None], ...] = ()


@dataclass(frozen=True)
class OCP:
    """A trajectory-optimization problem of the train, in continuous time.

    Attributes
    ----------
    model : Model
        The train.
    x0 : array_like, shape (6N,)
        Initial state.
    u0 : array_like, shape (2N,)
        Initial track speeds [m/s].
    limits : TrackLimits
        Track speed and acceleration limits.
    final_time : float or None
        Fixed final time [s], or None for a free final time (then ``time_bounds`` apply and
        ``objective.time`` weighs it).
    time_bounds : tuple of float
        ``(T_min, T_max)`` of a free final time [s].
    objective : Objective
        Objective weights and terms.
    path_constraints : tuple of Constraint
        Imposed at every node after the initial one (whose state is given).
    terminal : tuple of Constraint
        Imposed on the final state and track speeds.
    dolly_limits : bool
        Impose the hard dolly travel limits at every node.
    dolly_margin : float
        Distance every dolly keeps from its travel limits [m] (e.g. the end-zone width: an
        optimum that rides a dolly on a limit stops any re-simulation at the first error).
    dolly_friction : {"model", "complementarity"}
        The dollies' friction in the DAE form: the model's own (bristles, or the seed's
        smoothed sign), or the Coulomb law as complementarity constraints
        (:mod:`chs_ocp.ocp.coulomb`; relaxed models, implicit collocation).
    complementarity : float
        Relaxation ``tau`` of the complementarity products (scaled, :mod:`chs_ocp.ocp.coulomb`).
    """

    model: Model
    x0: np.ndarray
    u0: np.ndarray
    limits: TrackLimits = field(default_factory=TrackLimits)
    final_time: float | None = None
    time_bounds: tuple[float, float] = (1.0, 600.0)
    objective: Objective = field(default_factory=Objective)
    path_constraints: tuple[Constraint, ...] = ()
    terminal: tuple[Constraint, ...] = ()
    dolly_limits: bool = True
    dolly_margin: float = 0.0
    dolly_friction: Literal["model", "complementarity"] = "model"
    complementarity: float = 1e-3

    def __post_init__(self) -> None:
        nx, nu = self.model.nx, self.model.nu
        x0 = np.asarray(self.x0, dtype=float).ravel()
        u0 = np.asarray(self.u0, dtype=float).ravel()
        if x0.shape != (nx,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"OCP.x0 must be {nx} finite values, got shape {x0.shape}")
        if u0.shape != (nu,) or not np.all(np.isfinite(u0)):
            raise ValueError(f"OCP.u0 must be {nu} finite values, got shape {u0.shape}")
        if np.any(np.abs(u0) > self.limits.speed):
            raise ValueError(f"OCP.u0 exceeds the track speed limit {self.limits.speed} m/s")
        problem = self.model.check_state(x0)
        if problem:
            raise ValueError(f"OCP.x0 is not a valid state: {problem}")
        if self.final_time is not None and not self.final_time > 0:
            raise ValueError(f"OCP.final_time must be > 0 or None, got {self.final_time!r}")
        dolly = self.model.params.dolly
        if not 0.0 <= self.dolly_margin < 0.5 * (dolly.travel_max - dolly.travel_min):
            raise ValueError(f"OCP.dolly_margin must be in [0, half the dolly travel), got "
                             f"{self.dolly_margin!r}")
        if self.dolly_friction not in ("model", "complementarity"):
            raise ValueError(f"OCP.dolly_friction must be 'model' or 'complementarity', got "
                             f"{self.dolly_friction!r}")
        if self.dolly_friction == "complementarity" and not (
                self.model.relaxed and self.model.params.n_pig):
            raise ValueError("OCP.dolly_friction 'complementarity' needs a relaxed model with "
                             "dollies ([formulation] name = 'relaxed')")
        if not self.complementarity > 0:
            raise ValueError(f"OCP.complementarity must be > 0, got {self.complementarity!r}")
        lo, hi = self.time_bounds
        if not 0 < lo < hi:
            raise ValueError(f"OCP.time_bounds must satisfy 0 < T_min < T_max, got {lo, hi}")
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "u0", u0)

    def augmented_dynamics(self) -> ca.Function:
        """``zdot = F(z, a)`` with ``z = [x; V_t]`` and ``a = dV_t/dt`` (SX, named)."""
        f = self.model.dynamics()
        z = ca.SX.sym("z", self.model.nx + self.model.nu)
        a = ca.SX.sym("a", self.model.nu)
        x, vt = z[: self.model.nx], z[self.model.nx :]
        return ca.Function("ocp_dynamics", [z, a], [ca.vertcat(f(x, vt), a)],
                           ["z", "a"], ["zdot"])

    def augmented_dae(self) -> SemiExplicitDAE:
        """The augmented dynamics as the chain's free-body equations (semi-explicit DAE).

        The algebraic variables are the unknowns of the chain's linear system
        (:mod:`chs_ocp.physics.chain`: ``[nudot_1, lambda_1, nudot_2, ...]``, ``lambda_i = [F_PM_x,
        F_PM_y, F_DP_x, F_DP_y, N, T]``), scaled to order one: accelerations in m/s^2 and
        rad/s^2, forces in units of the MBC weight ``m g``, the dolly torque in ``m g x 1 m``.
        The residual is ``A(x, V_t, |N|) w - b(x, V_t, |N|)`` with the smooth ``|N|`` of the
        model, every row divided by its largest coefficient at the initial state. Its solution
        is the model's ``f`` (which takes a fixed number of Newton steps for ``|N|``: the same to
        its ``dolly_residual`` output).
        """
        model = self.model
        base = free_body_dae(model, self.residual_rows())
        z = ca.SX.sym("z", model.nx + model.nu)
        a = ca.SX.sym("a", model.nu)
        w = ca.SX.sym("w", base.guess.size1_out(0))
        x, vt = z[: model.nx], z[model.nx :]
        return SemiExplicitDAE(
            rhs=ca.Function("ocp_dae_rhs", [z, a, w], [ca.vertcat(base.rhs(x, vt, w), a)],
                            ["z", "a", "w"], ["zdot"]),
            alg=ca.Function("ocp_dae_alg", [z, a, w], [base.alg(x, vt, w)], ["z", "a", "w"],
                            ["res"]),
            guess=ca.Function("ocp_dae_guess", [z, a], [base.guess(x, vt)], ["z", "a"],
                              ["w"]),
        )

    def residual_rows(self) -> np.ndarray:
        """Largest coefficient of every row of the chain's system at the initial state, in the
        scaled unknowns (:func:`chs_ocp.physics.free_body.residual_rows`): the rows of the DAE
        residual are divided by it."""
        return residual_rows(self.model, self.x0, self.u0)
