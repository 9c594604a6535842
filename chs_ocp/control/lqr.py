"""LQR path following: state feedback on the measured coordinates of the design model.

:class:`LQRController` applies ``u = sat(u_ff - K (z - z_ref))`` on the coordinates of
:func:`chs_ocp.control.feedback.feedback_model`, with the curvature feed-forward ``u_ff`` of
:class:`chs_ocp.control.pathcontrol.PathController`. :func:`design_lqr` computes ``K`` with
``control.lqr`` or, with a sample time, ``control.dlqr`` on the ZOH model (Bryson weights,
:class:`LQRWeights`), on the nominal linearization of a relaxed model or the free-dolly model
of a seed one (:func:`chs_ocp.control.feedback.nominal_design`).

Reference. ``z_ref`` of MBC i is the steady motion at its reference curvature ``kappa_i``:
interpolated linearly in ``kappa_i`` between the coordinates of the design trim and of trims
at other curvatures (``turns``; by default those at the sharpest left and right curvature of a
mine path, :func:`reference_turns`), with the yaw rates (and their lateral filters)
``V kappa_i``. A turn differs from straight running in more than the yaw rate: the side slip
``beta`` turns the heading and gives a lateral velocity, and the tracks slip differently to
overcome the turning resistance; with the straight trim's values as the reference
(``turns=()``) the feedback reads these as errors and settles at an offset (60 deg crosscut at
R = 12 m, relaxed 3-MBC train, nominal design: MBC 3 10.5 cm off the path in the arc; 1.5 cm
with the trim at R = 12 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np

from chs_ocp.control.feedback import feedback_coordinates, feedback_model, sliding_deflections
from chs_ocp.control.linanalysis import discretize
from chs_ocp.control.pathcontrol import PathController, saturate
from chs_ocp.control.pathfollow import PathTracker, Reference
from chs_ocp.control.trim import Trim
from chs_ocp.control.trim import trim as trim_at
from chs_ocp.mine.path import Path
from chs_ocp.physics.model import Model

__all__ = ["LQRController", "LQRWeights", "design_lqr", "reference_turns"]


@dataclass(frozen=True)
class LQRWeights:
    """Bryson's-rule scales of the LQR: ``Q = diag(1/scale^2)``, ``R = I / track_speed^2``.

    The track slips and lateral filter states of a relaxed model are not weighted (stable
    states of the contacts, no objective of their own; the gain still uses them).

    Parameters
    ----------
    lateral_offset : float
        Acceptable ``e_y`` [m].
    heading_error : float
        Acceptable ``e_psi`` [rad].
    speed : float
        Acceptable error of ``v_x`` [m/s].
    lateral_speed : float
        Acceptable error of ``v_y`` [m/s].
    yaw_rate : float
        Acceptable error of ``omega`` [rad/s].
    dolly : float
        Acceptable error of the dolly positions ``e_D_k`` (free-dolly design) [m].
    dolly_force : float
        Acceptable elastic dolly friction force ``sigma0 z_k`` as a fraction of its Coulomb
        capacity ``mu (|N| + W)``, i.e. the bristle deflection against its sliding deflection
        (nominal relaxed design) [-]; default the shipped ``formulation.breakaway``, below
        which the mount is purely elastic.
    track_speed : float
        Acceptable track-speed correction [m/s].
    """

    lateral_offset: float = 0.05
    heading_error: float = math.radians(2.0)
    speed: float = 0.05
    lateral_speed: float = 0.05
    yaw_rate: float = 0.05
    dolly: float = 0.5
    dolly_force: float = 0.3
    track_speed: float = 0.2

    def scale(self, state: str, sliding: float = math.nan) -> float:
        """Scale of a feedback-coordinate name (``ey_2`` -> ``lateral_offset``; inf: not
        weighted); ``sliding``: the sliding deflection [m] of a bristle ``z_k``."""
        kind = state.rsplit("_", 1)[0]
        if kind == "z":
            return self.dolly_force * sliding
        return {"ey": self.lateral_offset, "epsi": self.heading_error, "vx": self.speed,
                "vy": self.lateral_speed, "omega": self.yaw_rate, "e_D": self.dolly,
                "s_R": math.inf, "s_L": math.inf, "vyf": math.inf, "wf": math.inf}[kind]


@dataclass
class LQRController(PathController):
    """State feedback on the measured coordinates: ``u = sat(u_ff - K (z - z_ref))``.

    Attributes
    ----------
    gain : numpy.ndarray, shape (2N, len(states))
        ``K`` (passed after ``max_track_speed``).
    states : tuple of str
        The feedback coordinates, the state labels of the design model
        (:func:`chs_ocp.control.feedback.feedback_model`; measured by
        :func:`chs_ocp.control.feedback.feedback_coordinates`).
    turns : tuple of Trim
        Trims at other curvatures than the design trim's, at its speed: the reference of every
        MBC is interpolated between them at its reference curvature (module docstring);
        empty: the design trim's with the yaw rates ``V kappa_i``.
    """

    gain: np.ndarray = field(kw_only=True)
    states: tuple[str, ...] = field(kw_only=True)
    turns: tuple[Trim, ...] = field(kw_only=True, default=())

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.gain.shape != (self.model.nu, len(self.states)):
            raise ValueError(f"gain has shape {self.gain.shape}, expected "
                             f"({self.model.nu}, {len(self.states)}) for states {self.states}")
        steady = sorted((self.trim, *self.turns), key=lambda tr: tr.path.curvature)
        self._curvatures = np.array([tr.path.curvature for tr in steady])
        self._table = np.array([  # (trims, coordinates)
            self.coordinates(tr.x, PathTracker(self.model, tr.path).errors(tr.x))
            for tr in steady])
        self._owner = np.array([int(name.rsplit("_", 1)[1]) - 1 for name in self.states])
        # the yaw rates and their lateral filters follow the reference curvature exactly
        self._yaw_rows = [
            [self.states.index(f"{kind}_{i}") for i in range(1, self.model.n_mbc + 1)]
            for kind in ("omega", "wf") if f"{kind}_1" in self.states]

    def coordinates(self, x, errors) -> np.ndarray:
        """Feedback coordinates (len(states),) of a state (nx,) with its path errors."""
        return feedback_coordinates(self.model, self.states, x, errors)

    def steady_coordinates(self, curvature, omega) -> np.ndarray:
        """``z_ref`` (len(states),) for the reference curvatures (N,) [1/m] and yaw rates (N,)
        [rad/s] of the MBCs (the coordinates of dolly k follow MBC k's curvature)."""
        last = self._curvatures.size - 1
        # fractional row of every MBC's curvature in the table, clamped at its ends
        where = np.interp(curvature, self._curvatures, np.arange(last + 1))[self._owner]
        low = np.floor(where).astype(int)
        high = np.minimum(low + 1, last)
        columns = np.arange(len(self.states))
        z_ref = ((1.0 - (where - low)) * self._table[low, columns]
                 + (where - low) * self._table[high, columns])
        for rows in self._yaw_rows:
            z_ref[rows] = omega
        return z_ref

    def step(self, t: float, x) -> np.ndarray:
        """Track speeds (2N,) [m/s] for the state ``x`` (nx,) at time ``t`` [s]."""
        e, u_ff, omega = self._errors(x)
        return saturate(u_ff - self.gain @ (self.coordinates(x, e)
                                            - self.steady_coordinates(e.curvature, omega)),
                        self.max_track_speed)

    __call__ = step

    def transfer(self) -> control.StateSpace:
        """The static gain as a system from the feedback coordinates to the inputs."""
        return control.ss(np.zeros((0, 0)), np.zeros((0, self.gain.shape[1])),
                          np.zeros((self.gain.shape[0], 0)), self.gain)


def design_lqr(
    model: Model,
    trim: Trim,
    weights: LQRWeights | None = None,
    dt: float | None = None,
    max_track_speed: float = 1.5,
    reference: Reference | None = None,
    free_dollies: bool | None = None,
    turns: tuple[Trim, ...] | None = None,
) -> tuple[LQRController, control.StateSpace]:
    """LQR on :func:`chs_ocp.control.feedback.feedback_model` about a trim.

    Parameters
    ----------
    model : Model
        Plant model.
    trim : Trim
        Design operating point (straight or turning).
    weights : LQRWeights, optional
        Bryson scales.
    dt : float, optional
        Sample time [s]: ``control.dlqr`` on the ZOH model; None: ``control.lqr``.
    max_track_speed : float
        Saturation [m/s].
    reference : Path or ReferencePath, optional
        The path to follow (default the trim's line or circle).
    free_dollies : bool, optional
        Design on the frictionless-dolly model (True) or the nominal linearization (False);
        default nominal for a relaxed model, free dollies for a seed one (see
        :mod:`chs_ocp.control.feedback`).
    turns : tuple of Trim, optional
        Trims of the reference (:class:`LQRController`); default :func:`reference_turns`,
        ``()``: the design trim's with the yaw rates of the reference curvature.

    Returns
    -------
    controller : LQRController
    plant : control.StateSpace
        The continuous-time model it was designed on.

    Raises
    ------
    TrimError
        If the train has no trim at a curvature of the default ``turns``.
    """
    w = weights or LQRWeights()
    plant = feedback_model(model, trim, free_dollies)
    sliding = dict(zip((f"z_{k}" for k in range(2, model.n_mbc + 1)),
                       sliding_deflections(model, trim), strict=True))
    q = np.diag([1.0 / w.scale(name, sliding.get(name, math.nan)) ** 2
                 for name in plant.state_labels])
    r = np.eye(plant.ninputs) / w.track_speed**2
    gain = control.lqr(plant, q, r)[0] if dt is None else control.dlqr(
        discretize(plant, dt), q, r)[0]
    if turns is None:
        turns = reference_turns(model, trim, reference)
    return LQRController(model, trim, max_track_speed, reference, gain=np.asarray(gain),
                         states=tuple(plant.state_labels), turns=tuple(turns)), plant


def reference_turns(model: Model, design: Trim, reference: Reference | None = None
                    ) -> tuple[Trim, ...]:
    """Trims at the sharpest left and right curvatures of a reference, other than the design
    trim's (at its speed; none for the trim's own line or circle).

    Parameters
    ----------
    model : Model
        Plant model.
    design : Trim
        The design trim.
    reference : Path or ReferencePath, optional
        The reference (default the design trim's line or circle).

    Returns
    -------
    tuple of Trim
        Sorted by curvature.
    """
    reference = design.path if reference is None else reference
    at = reference.grid if isinstance(reference, Path) else 0.0
    curvature = np.asarray(reference.point(at)[3], dtype=float)
    extremes = sorted({float(curvature.min()), float(curvature.max())}
                      - {design.path.curvature})
    return tuple(trim_at(model, design.speed, math.inf if k == 0.0 else 1.0 / k)
                 for k in extremes)
