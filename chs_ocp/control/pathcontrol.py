"""Reference tracking and curvature feed-forward shared by the linear path-following controllers.

Every control step projects each MBC centre on the reference (the line or circle of the design
trim, or any mine path :class:`chs_ocp.mine.path.Path`) with
:class:`chs_ocp.control.pathfollow.PathTracker` (lateral offset, heading error, and the
curvature ``kappa_i`` at its progress, continued from the previous step). The feed-forward is,
per MBC, the trim track speeds plus the kinematic change of the track-speed difference to yaw
at ``V kappa_i``, ``VtR_i, VtL_i = u*_i +- (V kappa_i - Omega*) B_i / 2``; the controllers add
their feedback correction and :func:`saturate` every track speed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chs_ocp.control.pathfollow import PathErrors, PathTracker, Reference
from chs_ocp.control.trim import Trim
from chs_ocp.physics.model import Model

__all__ = ["PathController", "saturate"]


def saturate(u: np.ndarray, limit: float) -> np.ndarray:
    """Track speeds clipped to ``[-limit, limit]`` [m/s]."""
    return np.clip(u, -limit, limit)


@dataclass
class PathController:
    """Reference tracking and curvature feed-forward shared by the two controllers.

    Attributes
    ----------
    model : Model
        Plant model.
    trim : Trim
        Design operating point (speed, track speeds, side-slip).
    max_track_speed : float
        Saturation of every track speed [m/s].
    reference : Path or ReferencePath, optional
        The path followed; default the trim's line or circle.
    """

    model: Model
    trim: Trim
    max_track_speed: float
    reference: Reference | None = None
    _tracker: PathTracker = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.reference is None:
            self.reference = self.trim.path
        self._tracker = PathTracker(self.model, self.reference)
        self._treads = np.array([m.tread for m in self.model.params.mbcs])

    def reset(self) -> None:
        """Forget the progress along the reference (the next step projects globally)."""
        self._tracker.reset()

    def _errors(self, x) -> tuple[PathErrors, np.ndarray, np.ndarray]:
        """Path errors, feed-forward track speeds (2N,) and reference yaw rates (N,)."""
        e = self._tracker.errors(x)
        omega = self.trim.speed * e.curvature
        half = 0.5 * (omega - self.trim.x[5 : self.model.n_plant : 6]) * self._treads
        return e, self.trim.u + np.ravel(np.column_stack([half, -half])), omega
