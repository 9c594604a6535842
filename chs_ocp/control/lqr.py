"""LQR path following: state feedback on the measured coordinates of the design model.

:class:`LQRController` applies ``u = sat(u_ff - K (z - z_ref))`` on the coordinates of
:func:`chs_ocp.control.feedback.feedback_model`, ``z_ref`` the trim's with the yaw rates
``V kappa_i`` of the reference curvature (:class:`chs_ocp.control.pathcontrol.PathController`);
:func:`design_lqr` computes ``K`` with ``control.lqr`` or, with a sample time,
``control.dlqr`` on the ZOH model (Bryson weights, :class:`LQRWeights`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np

from chs_ocp.control.feedback import feedback_model, feedback_names
from chs_ocp.control.linanalysis import discretize
from chs_ocp.control.pathcontrol import PathController, saturate
from chs_ocp.control.pathfollow import PathErrors, PathTracker, Reference
from chs_ocp.control.trim import Trim
from chs_ocp.physics.model import Model

__all__ = ["LQRController", "LQRWeights", "design_lqr"]


@dataclass(frozen=True)
class LQRWeights:
    """Bryson's-rule scales of the LQR: ``Q = diag(1/scale^2)``, ``R = I / track_speed^2``.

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
        Acceptable error of the dolly positions ``e_D_i`` [m].
    track_speed : float
        Acceptable track-speed correction [m/s].
    """

    lateral_offset: float = 0.05
    heading_error: float = math.radians(2.0)
    speed: float = 0.05
    lateral_speed: float = 0.05
    yaw_rate: float = 0.05
    dolly: float = 0.5
    track_speed: float = 0.2

    def scale(self, state: str) -> float:
        """Scale of a feedback-coordinate name (``ey_2`` -> ``lateral_offset``)."""
        kind = state.rsplit("_", 1)[0]
        return {"ey": self.lateral_offset, "epsi": self.heading_error, "vx": self.speed,
                "vy": self.lateral_speed, "omega": self.yaw_rate, "e_D": self.dolly}[kind]


@dataclass
class LQRController(PathController):
    """State feedback on the measured coordinates: ``u = sat(u_ff - K (z - z_ref))``.

    Attributes
    ----------
    gain : numpy.ndarray, shape (2N, 6N - 1)
        ``K`` on the states of :func:`feedback_model` (passed after ``max_track_speed``).
    """

    gain: np.ndarray = field(kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        trim_errors = PathTracker(self.model, self.trim.path).errors(self.trim.x)
        self._z_trim = self.coordinates(self.trim.x, trim_errors)
        self._omega_rows = [k for k, name in enumerate(feedback_names(self.model.n_mbc))
                            if name.startswith("omega_")]

    def coordinates(self, x, errors: PathErrors) -> np.ndarray:
        """Feedback coordinates (6N - 1,) of a state (6N,) with its path errors."""
        full = np.asarray(x, dtype=float)
        state = full[: self.model.n_plant].reshape(self.model.n_mbc, 6)
        e_d = np.asarray(self.model.functions().reach(self.model.extend(
            full[: self.model.n_plant], np.zeros(self.model.nu)))[1], dtype=float).ravel()
        rows = np.column_stack([errors.lateral, errors.heading_err, state[:, 3:]])
        return np.concatenate([[*([e_d[i - 1]] if i else []), *rows[i]]
                               for i in range(self.model.n_mbc)])

    def step(self, t: float, x) -> np.ndarray:
        """Track speeds (2N,) [m/s] for the state ``x`` (6N,) at time ``t`` [s]."""
        e, u_ff, omega = self._errors(x)
        z_ref = self._z_trim.copy()
        z_ref[self._omega_rows] = omega
        return saturate(u_ff - self.gain @ (self.coordinates(x, e) - z_ref),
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
    free_dollies: bool = True,
) -> tuple[LQRController, control.StateSpace]:
    """LQR on :func:`feedback_model` about a trim.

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
    free_dollies : bool
        Design on the frictionless-dolly model (default; see :mod:`chs_ocp.control.feedback`).

    Returns
    -------
    controller : LQRController
    plant : control.StateSpace
        The continuous-time model it was designed on.
    """
    w = weights or LQRWeights()
    plant = feedback_model(model, trim, free_dollies)
    q = np.diag([1.0 / w.scale(name) ** 2 for name in plant.state_labels])
    r = np.eye(plant.ninputs) / w.track_speed**2
    gain = control.lqr(plant, q, r)[0] if dt is None else control.dlqr(
        discretize(plant, dt), q, r)[0]
    return LQRController(model, trim, max_track_speed, reference, gain=np.asarray(gain)), plant
