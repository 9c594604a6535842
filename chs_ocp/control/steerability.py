"""The tightest steady turn a floor allows, what limits it, and whether it is real.

A skid-steered MBC turns by sliding its tracks sideways against the floor's lateral
resistance (``mu_y``, eq. 4.19) while the outer track's thrust (eqs. 4.16-4.18: cohesion,
friction angle and the shear deformation modulus ``K``) and the inner track's braking turn it.
:func:`tightest_radius` finds the smallest radius with a steady left turn (a trim,
:func:`chs_ocp.control.trim.trim`) at a path speed by bisection over the radius, taking the
feasible radii to be ``[R*, inf)``, and names what stops a tighter one:

- ``"geometry"``: the chain does not fit on the circle (a pig out of reach, a dolly beyond its
  travel); it does not depend on the floor or the speed;
- ``"track speed"``: the fastest track reaches the drive's limit (the NMPC's
  ``track_speed_max``);
- ``"traction"``: no steady turn exists: the outer track's thrust saturates (its slip, and so
  its speed, grow without bound as the radius falls to ``R*``).

On a Coulomb floor the turning resistance hardly depends on the yaw rate, so where traction
is the limit there should be no steady turn at any radius at which the resistance is fully
developed. The smoothed friction (``erf(v / eps)``, ``smoothing.velocity``) develops it only
once the tracks' lateral sliding speeds, about ``omega l / 2`` at the track ends, exceed a few
``eps``: below that the floor acts as a viscous damper and the model turns by creeping.
:func:`tightest_radius` therefore repeats the search with half the smoothing velocity: if the
tightest turn's yaw rate falls with it (by more than ``CREEP_RATIO``), the turn exists only
within the smoothing (``Steerability.creep``), and the exact floor holds none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from chs_ocp.control.trim import TrimError, TrimOptions, trim
from chs_ocp.physics.model import Model

__all__ = ["CREEP_RATIO", "Steerability", "tightest_radius"]

CREEP_RATIO = 0.75
"""The tightest turn is creep if halving the smoothing velocity brings its yaw rate below this
fraction of what it was (a Coulomb limit would not move; creep halves)."""


@dataclass(frozen=True)
class Steerability:
    """The tightest steady left turn of a model at a speed (:func:`tightest_radius`).

    Attributes
    ----------
    speed : float
        Path speed of MBC 1 [m/s].
    radius : float
        Tightest radius with a steady turn within the track speed limit [m], to the
        bisection's tolerance (``r_min`` if that one turns; ``inf`` if not even ``r_max``
        does).
    track_speed : float
        The fastest track at that radius [m/s] (nan if there is no turn).
    limit : str
        What stops a tighter turn: ``"geometry"``, ``"track speed"``, ``"traction"`` (module
        docstring) or ``"none"`` (``r_min`` turns).
    reason : str
        The trim's message just inside the radius ("" if the limit is ``"none"``).
    creep : bool or None
        Whether the tightest turn exists only within the friction smoothing (its yaw rate
        scales with ``smoothing.velocity``); None where not checked (limit ``"geometry"`` or
        ``"none"``, or ``check_creep=False``).
    """

    speed: float
    radius: float
    track_speed: float
    limit: str
    reason: str
    creep: bool | None = None

    @property
    def yaw_rate(self) -> float:
        """Yaw rate of the tightest turn [rad/s] (0 if there is none)."""
        return self.speed / self.radius

    def summary(self) -> str:
        """One line: radius, limit, and a warning if the turn is creep."""
        if math.isinf(self.radius):
            head = f"no steady turn at {self.speed:g} m/s ({self.limit})"
        else:
            head = (f"tightest steady turn at {self.speed:g} m/s: radius {self.radius:.3g} m "
                    f"(fastest track {self.track_speed:.3g} m/s; limit: {self.limit})")
        if self.creep:
            head += ("; only by creep within the friction smoothing: the exact (Coulomb) floor "
                     "holds no steady turn")
        return head


def _turns(model: Model, speed: float, radius: float,
           options: TrimOptions) -> tuple[float | None, TrimError | None]:
    """The fastest track of the steady turn, or None and the trim's error."""
    try:
        _, u = trim(model, speed, radius, options)
    except TrimError as exc:
        return None, exc
    return float(np.max(np.abs(np.asarray(u, dtype=float)))), None


def _search(model: Model, speed: float, options: TrimOptions, r_min: float, r_max: float,
            rtol: float) -> Steerability:
    """Bisection (geometric) over the radius between ``r_min`` and ``r_max``."""
    fastest, error = _turns(model, speed, r_max, options)
    if fastest is None:
        return Steerability(speed, math.inf, math.nan, error.kind, str(error))
    inner, _ = _turns(model, speed, r_min, options)
    if inner is not None:
        return Steerability(speed, r_min, inner, "none", "")
    low, high = r_min, r_max
    while high / low > 1.0 + rtol:
        mid = math.sqrt(low * high)
        turning, mid_error = _turns(model, speed, mid, options)
        if turning is None:
            low, error = mid, mid_error
        else:
            high, fastest = mid, turning
    reason = str(error).splitlines()[0] if error is not None else ""
    return Steerability(speed, high, fastest, error.kind if error is not None else "none",
                        reason)


def _half_smoothing(model: Model) -> Model:
    params = model.params
    smoothing = params.smoothing.replace(velocity=0.5 * params.smoothing.velocity)
    return replace(model, params=params.replace(smoothing=smoothing))


def tightest_radius(model: Model, speed: float, max_track_speed: float = 1.0,
                    r_min: float = 1.0, r_max: float = 200.0, rtol: float = 1e-3,
                    check_creep: bool = True) -> Steerability:
    """The tightest steady left turn of ``model`` at ``speed``, its limit and whether it is
    creep (module docstring).

    Parameters
    ----------
    model : Model
        One MBC or a chain, with the floor in question (smoothed, the model file's options).
    speed : float
        Path speed of MBC 1 [m/s], > 0.
    max_track_speed : float
        Limit of ``|VtR|, |VtL|`` [m/s] (the NMPC's ``track_speed_max``), > 0.
    r_min, r_max : float
        Radii searched [m], ``0 < r_min < r_max``.
    rtol : float
        Relative tolerance of the radius, > 0.
    check_creep : bool
        Whether to repeat the search with half the smoothing velocity where the limit is
        traction or track speed (about twice the cost).

    Returns
    -------
    Steerability

    Raises
    ------
    ValueError
        A speed, radius range, tolerance or track speed limit that is not positive, naming it.
    """
    for name, value in (("speed", speed), ("max_track_speed", max_track_speed),
                        ("r_min", r_min), ("rtol", rtol)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"tightest_radius: {name} must be a positive number, got {value}")
    if not r_max > r_min:
        raise ValueError(f"tightest_radius: r_max must be > r_min = {r_min} m, got {r_max}")
    options = TrimOptions(max_track_speed=max_track_speed)
    found = _search(model, speed, options, r_min, r_max, rtol)
    if not check_creep or found.limit in ("geometry", "none") or math.isinf(found.radius):
        return found
    sharper = _search(_half_smoothing(model), speed, options, r_min, r_max, rtol)
    return replace(found, creep=bool(sharper.yaw_rate < CREEP_RATIO * found.yaw_rate))
