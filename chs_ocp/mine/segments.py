"""Segments of a mine path: straights and curvature-continuous turns, as pieces in arc length.

A turn is clothoid - circular arc - clothoid: the curvature ramps linearly from 0 to
``+-1/radius`` over ``transition_length``, stays there, and ramps back, so the curvature is
continuous (its derivative jumps at the ramp ends, as on a road or rail transition curve)::

    curvature
      1/R |        ______________
          |       /              \\
        0 |______/                \\________
           straight  clothoid  arc  clothoid  straight        -> arc length s

Every segment is a list of pieces ``(length, initial curvature, curvature rate)``. Within a
piece the heading is a polynomial of the arc length (quadratic on a clothoid); the position is
its integral, evaluated by 24-node Gauss-Legendre quadrature from the start of the piece
(:func:`advance`; exact to round-off for the pieces allowed here), so the geometry of
:class:`chs_ocp.mine.path.Path` is exact.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

__all__ = ["Segment", "Straight", "Turn", "advance", "positive"]

_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(24)
_NODES, _WEIGHTS = 0.5 * (_NODES + 1.0), 0.5 * _WEIGHTS  # on [0, 1]


def positive(owner: str, name: str, value: object, unit: str) -> float:
    """``value`` as a finite float > 0, else a ``ValueError`` naming ``owner.name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
            math.isfinite(value) and value > 0.0):
        raise ValueError(f"{owner}.{name}: must be a finite number > 0 [{unit}], got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Straight:
    """A straight segment.

    Attributes
    ----------
    length : float
        Arc length [m], > 0.
    """

    length: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "length", positive("Straight", "length", self.length, "m"))

    def pieces(self) -> list[tuple[float, float, float]]:
        """``[(length [m], initial curvature [1/m], curvature rate [1/m^2])]``."""
        return [(self.length, 0.0, 0.0)]


@dataclass(frozen=True)
class Turn:
    """A clothoid - arc - clothoid turn (curvature-continuous).

    Each clothoid turns by ``transition_length / (2 radius)``, so the arc is
    ``|angle| radius - transition_length`` long and the whole turn
    ``|angle| radius + transition_length``; the arc's centre is shifted away from the straights
    by about ``transition_length^2 / (24 radius)`` compared with a plain arc.

    Attributes
    ----------
    angle_deg : float
        Heading change [deg], positive to the left (counter-clockwise), ``0 < |angle| < 360``.
    radius : float
        Radius of the circular arc [m], > 0.
    transition_length : float
        Length of each clothoid [m], ``0 < transition_length <= |angle| radius`` (equality:
        no arc, the clothoids meet at the peak curvature).
    """

    angle_deg: float
    radius: float
    transition_length: float

    def __post_init__(self) -> None:
        angle = self.angle_deg
        if isinstance(angle, bool) or not isinstance(angle, numbers.Real) or not (
                0.0 < abs(angle) < 360.0):
            raise ValueError(f"Turn.angle_deg: must be a number with 0 < |angle| < 360 [deg], "
                             f"got {angle!r}")
        object.__setattr__(self, "angle_deg", float(angle))
        object.__setattr__(self, "radius", positive("Turn", "radius", self.radius, "m"))
        length = positive("Turn", "transition_length", self.transition_length, "m")
        object.__setattr__(self, "transition_length", length)
        if length > abs(math.radians(angle)) * self.radius * (1.0 + 1e-12):
            raise ValueError(
                f"Turn.transition_length: must be <= |angle| radius = "
                f"{abs(math.radians(angle)) * self.radius:g} m (the two clothoids turn by "
                f"transition_length / radius), got {length:g} m")

    def pieces(self) -> list[tuple[float, float, float]]:
        """Clothoid, arc (if any) and clothoid as ``(length, curvature, curvature rate)``."""
        kappa = math.copysign(1.0 / self.radius, self.angle_deg)
        ramp = self.transition_length
        arc = abs(math.radians(self.angle_deg)) * self.radius - ramp
        middle = [(arc, kappa, 0.0)] if arc > 1e-9 * ramp else []
        return [(ramp, 0.0, kappa / ramp), *middle, (ramp, kappa, -kappa / ramp)]


Segment = Straight | Turn


def advance(xy0: np.ndarray, theta0: np.ndarray, kappa0: np.ndarray, rate: np.ndarray,
             sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose and curvature at ``sigma`` into pieces starting at ``xy0`` (n, 2), ``theta0`` ...

    All inputs broadcast to the shape of ``sigma`` (n,); returns ``xy`` (n, 2), heading (n,)
    and curvature (n,), the position by Gauss-Legendre quadrature of the unit tangent.

    Parameters
    ----------
    xy0 : numpy.ndarray, shape (n, 2)
        Start positions of the pieces [m].
    theta0 : numpy.ndarray, shape (n,)
        Start headings [rad].
    kappa0 : numpy.ndarray, shape (n,)
        Initial curvatures [1/m].
    rate : numpy.ndarray, shape (n,)
        Curvature rates [1/m^2].
    sigma : numpy.ndarray, shape (n,)
        Arc length into each piece [m].

    Returns
    -------
    xy : numpy.ndarray, shape (n, 2)
        Positions [m].
    heading, curvature : numpy.ndarray, shape (n,)
        [rad, 1/m].
    """
    nodes = sigma[:, None] * _NODES[None, :]
    heading = theta0[:, None] + kappa0[:, None] * nodes + 0.5 * rate[:, None] * nodes**2
    xy = xy0 + sigma[:, None] * np.stack([np.cos(heading) @ _WEIGHTS,
                                          np.sin(heading) @ _WEIGHTS], axis=-1)
    return (xy, theta0 + kappa0 * sigma + 0.5 * rate * sigma**2, kappa0 + rate * sigma)
