"""What the NMPC predicts with: the identified kinematics, or the model file's chain itself.

A prediction gives the program of :mod:`chs_ocp.mpc.program` its stage-wise pieces: the state
of a node (``n_state`` values per node), the extra variables of a stage (``n_extra``), the
equations that join a node to the next (``stage``), the node rows that need the dynamics
(``node_rows``), and, for the warm start, a roll-out and a guess of the extra variables.

- :class:`KinematicPrediction` (``[mpc] prediction = "kinematic"``, the fast surrogate): the
  poses of the free MBCs, one RK4 step of the ICR kinematics per period
  (:mod:`chs_ocp.mpc.kinematic_model`).
- :class:`DynamicPrediction` (``"dynamic"``): the model file's whole state (relaxed
  formulation: velocities, track slips, lateral filters, dolly bristles), Radau IIA
  collocation of the chain's free-body DAE (:mod:`chs_ocp.physics.free_body`) on every
  period, the track speeds held (the plant's zero-order hold). Radau IIA is L-stable, so one
  element per period of 0.2 s resolves the slow modes (the poses, the slips: time constant
  ``2 l / (3 V)``, seconds) and damps the fast ones (the lateral filters, the dolly rails:
  tens of milliseconds) without a step limit. Its rows: every track's slip within the
  traction limit (:func:`slip_limit`) and every pin's force within its rating, softened by a
  slack per node.

Variables of the dynamic prediction are scaled by :meth:`Model.state_scales` (the program
sees ``x / scale``), so that a millimetre of bristle and a metre of position weigh alike.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from chs_ocp.mpc.dynamic_model import dynamic_step
from chs_ocp.mpc.kinematic_model import (
    KinematicParams,
    kinematic_step,
    parametric_kinematic_step,
)
from chs_ocp.physics.free_body import free_body_dae, residual_rows, unknown_scales
from chs_ocp.physics.model import Model
from chs_ocp.sim.collocation import Radau

__all__ = ["DynamicPrediction", "KinematicPrediction", "NodeRows", "slip_limit",
           "traction_usage"]


def traction_usage(slip, shear_modulus: float, length: float):
    """Fraction of the floor's maximum thrust ``c A + W tan(phi)`` that a track at ``slip``
    develops under uniform pressure (Wong's 4.16 with ``j = s x``)::

        F / F_max = 1 - K / (s l) (1 - exp(-s l / K))

    Parameters
    ----------
    slip : float or numpy.ndarray
        Slip ``s`` [-], > 0.
    shear_modulus, length : float
        ``K`` and the contact length ``l`` [m].

    Returns
    -------
    float or numpy.ndarray
        ``F / F_max`` [-], the shape of ``slip``.
    """
    r = np.asarray(slip, dtype=float) * length / shear_modulus
    return 1.0 - (1.0 - np.exp(-r)) / r


def slip_limit(fraction: float, shear_modulus: float, length: float) -> float:
    """The slip at which a track develops ``fraction`` of the floor's maximum thrust
    (:func:`traction_usage` inverted; ``0 < fraction < 1``)."""
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"traction fraction must be in (0, 1), got {fraction!r}")
    return brentq(lambda s: traction_usage(s, shear_modulus, length) - fraction, 1e-12, 1e6,
                  xtol=1e-14)


class NodeRows(NamedTuple):
    """Rows of one kind at a node, ``lower <= rows <= upper`` (softened by a slack).

    Attributes
    ----------
    kind : str
        Name (``"traction"``, ``"pin"``).
    rows : casadi.SX
        The constrained expressions.
    lower, upper : float
        Bounds.
    """

    kind: str
    rows: ca.SX
    lower: float
    upper: float


class KinematicPrediction:
    """The ICR kinematics of the free MBCs (module docstring).

    Parameters
    ----------
    kin : KinematicParams
        Coefficients of every MBC.
    free : tuple of int
        The free MBCs.
    period : float
        Control period [s].
    """

    n_extra = 0
    mapped = False
    slack_kinds: tuple[str, ...] = ()

    def __init__(self, kin: KinematicParams, free: tuple[int, ...], period: float,
                 parametric: bool = False) -> None:
        self.free = tuple(free)
        mine = kin.subset(self.free)
        self.parametric = parametric
        # fixed: the coefficients are constants of the program (the NMPC without an
        # estimator); parametric: the program's parameters (:meth:`update`)
        self.step = (parametric_kinematic_step(mine.tread, period) if parametric
                     else kinematic_step(mine, period))
        self.n_state = 3 * len(self.free)
        self.n_param = 3 * len(self.free) if parametric else 0
        self.values = mine.coefficients() if parametric else np.zeros(0)
        self.cols = np.concatenate([np.arange(6 * i, 6 * i + 3) for i in self.free])

    def measured(self, x: np.ndarray) -> np.ndarray:
        """The node state of a measured plant state ``x``: the free MBCs' poses (3F,)."""
        return np.asarray(x, dtype=float)[self.cols]

    def poses(self, q):
        """Poses (3F) of a node state (symbolic or numeric, last axis)."""
        return q

    def update(self, kin: KinematicParams) -> None:
        """Predict with other coefficients from now on (:attr:`values`, the program's
        ``model`` parameters: nothing is built again; a parametric prediction only)."""
        if not self.parametric:
            raise ValueError("this kinematic prediction was built with fixed coefficients "
                             "(parametric=False)")
        self.values = kin.subset(self.free).coefficients()

    def _step(self, q, u, theta):
        return self.step(q, u, theta) if self.parametric else self.step(q, u)

    def stage(self, q, u, c, q_next, theta) -> ca.SX:
        """Equations ``= 0`` from node ``k`` to ``k + 1`` (``theta``: the coefficients of
        the free MBCs, :attr:`values`, if parametric)."""
        return q_next - self._step(q, u, theta)

    def node_rows(self, q, c) -> list[NodeRows]:
        """Rows at a node ``k >= 1`` (``c``: the extra variables of stage ``k``, None at the
        last node)."""
        return []

    def rollout(self, q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The node state one period on."""
        return np.asarray(self._step(q, u, self.values)).ravel()

    def extra_guess(self, q: np.ndarray, u: np.ndarray, q_next: np.ndarray) -> np.ndarray:
        """Extra variables of a stage for its end states (none)."""
        return np.zeros(0)


class DynamicPrediction:
    """The model file's chain, Radau collocation of its free-body DAE (module docstring).

    Parameters
    ----------
    model : Model
        The controller's model (relaxed formulation).
    period : float
        Control period [s].
    degree : int
        Radau collocation points per period.
    traction : float
        Fraction of the floor's maximum thrust a track may use (:func:`slip_limit`).
    pin_force_max : float or None
        Rating of every pin [N]; None: no pin rows.
    """

    mapped = True
    n_param = 0
    values = np.zeros(0)
    """No program parameters: the floor is the model file's (the estimated floor as a
    parameter is not done yet)."""

    def __init__(self, model: Model, period: float, degree: int, traction: float,
                 pin_force_max: float | None) -> None:
        if not model.relaxed:
            raise ValueError("the dynamic prediction needs a relaxed model "
                             "([formulation] name = 'relaxed')")
        self.model, self.period, self.degree = model, float(period), int(degree)
        n = model.n_mbc
        self.n_state = model.nx
        self.scale = model.state_scales()
        # a reference state for the residual's row scaling: the train at rest, straight
        x_ref = model.initial_state()
        self.dae = free_body_dae(model, residual_rows(model, x_ref, np.zeros(model.nu)))
        self._w_scale = unknown_scales(model)
        self.n_w = self._w_scale.size
        self.n_extra = self.degree * (self.n_state + self.n_w)
        self.n_gap, self.n_path = self.n_state, self.n_extra
        self._radau = Radau(self.degree)
        self.pose_cols = np.concatenate([np.arange(6 * i, 6 * i + 3) for i in range(n)])
        self.slip_cols = model.n_plant + np.arange(2 * n)
        terrain, track = model.params.terrain, model.params.mbcs[0]
        self.slip_max = slip_limit(traction, terrain.shear_modulus, track.track_length)
        self.pin_force_max = pin_force_max
        self.slack_kinds = ("traction",) + (("pin",) if pin_force_max and model.params.n_pig
                                            else ())
        # the dollies' bristles are held at their measured deflection over the horizon
        self._held = np.ones(model.nx)
        self._held[model.n_plant + 4 * n : model.nx] = 0.0
        self._step = dynamic_step(model, period)
        q, q_next = ca.SX.sym("q", self.n_state), ca.SX.sym("q_next", self.n_state)
        u, c = ca.SX.sym("u", model.nu), ca.SX.sym("c", self.n_extra)
        self._stage = ca.Function("dynamic_stage", [q, u, c, q_next],
                                  [*self.stage(q, u, c, q_next)],
                                  ["q", "u", "c", "q_next"], ["gap", "collocation"])

    # ---------------------------------------------------------------- node states
    def measured(self, x: np.ndarray) -> np.ndarray:
        """The scaled node state of a measured plant state ``x`` (nx,)."""
        return np.asarray(x, dtype=float)[: self.n_state] / self.scale

    def poses(self, q):
        """Poses (3N) of a scaled node state (symbolic (nx,) or numeric (..., nx))."""
        if isinstance(q, np.ndarray):
            return q[..., self.pose_cols] * self.scale[self.pose_cols]
        return q[self.pose_cols.tolist()] * self.scale[self.pose_cols]

    def _split(self, c):
        d, nx = self.degree, self.n_state
        xc = [c[j * nx : (j + 1) * nx] for j in range(d)]
        wc = [c[d * nx + j * self.n_w : d * nx + (j + 1) * self.n_w] for j in range(d)]
        return xc, wc

    def stage(self, q, u, c, q_next) -> tuple[ca.SX, ca.SX]:
        """Continuity (the gap, ``q_next`` minus the polynomial's end) and collocation
        equations of one period (scaled)."""
        xc, wc = self._split(c)
        s = self.scale
        rates = [self._held * self.dae.rhs(x * s, u, w) / s for x, w in zip(xc, wc, strict=True)]
        end, slopes = self._radau.equations(q, xc, rates, self.period)
        rows = []
        for slope, x, w in zip(slopes, xc, wc, strict=True):
            rows += [slope, self.dae.alg(x * s, u, w)]
        return q_next - end, ca.vertcat(*rows)

    def stage_function(self) -> ca.Function:
        """:meth:`stage` as one SX Function ``(q, u, c, q_next) -> (gap, collocation)``,
        built once (the program maps it over the stages, so that its compiled code and
        derivatives exist once)."""
        return self._stage

    def node_rows(self, q, c) -> list[NodeRows]:
        """Slips within the traction limit at the node; pin forces within their rating at the
        first collocation point of the node's stage (``c``; none at the last node)."""
        slips = q[self.slip_cols.tolist()] * self.scale[self.slip_cols]
        rows = [NodeRows("traction", slips, -self.slip_max, self.slip_max)]
        if "pin" in self.slack_kinds and c is not None:
            w = self._split(c)[1][0] * self._w_scale
            pins = [ca.sqrt(w[9 * j + 3] ** 2 + w[9 * j + 4] ** 2 + 1.0)  # +1 N²: smooth at 0
                    for j in range(self.model.params.n_pig)]
            rows.append(NodeRows("pin", ca.vertcat(*pins), -np.inf, self.pin_force_max))
        return rows

    # ---------------------------------------------------------------- warm start
    def rollout(self, q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The scaled node state one period on (RK4 of the model, :func:`dynamic_step`)."""
        return np.asarray(self._step(q * self.scale, u)).ravel() / self.scale

    def extra_guess(self, q: np.ndarray, u: np.ndarray, q_next: np.ndarray) -> np.ndarray:
        """Collocation states interpolated between the nodes, the chain's unknowns there."""
        xc = self._radau.interpolate(q, q_next)
        wc = [np.asarray(self.dae.guess(x * self.scale, u)).ravel() for x in xc]
        return np.concatenate(xc + wc)

