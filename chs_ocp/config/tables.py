"""The leaf tables of a model file, declared (:mod:`chs_ocp.config.declare`): one frozen,
keyword-only dataclass per table, every field with its unit, description, plausible and usual
range. :mod:`chs_ocp.config.params` assembles them into :class:`ModelParams` (and is where
they are imported from).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal, Self

from pydantic import model_validator

from chs_ocp.config.declare import RuleError, choice, declared, quantity

__all__ = ["DollyParams", "FormulationParams", "MBCParams", "PigParams", "SmoothingParams",
           "TerrainParams"]


class _Table:
    """Mixin of the leaf tables: ``replace`` and ``to_dict``."""

    def replace(self, **changes: Any) -> Self:
        """Return a copy with ``changes`` applied (validated again), see ``dataclasses.replace``."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, float]:
        """Return the table as in a model file (SI units, file key names)."""
        return dataclasses.asdict(self)  # type: ignore[call-overload]


@declared
class TerrainParams(_Table):
    """Floor (terrain) parameters of the track-soil model (eqs. 4.1, 4.18, 4.19).

    Attributes
    ----------
    cohesion : float
        Apparent cohesion c [Pa].
    friction_angle_deg : float
        Angle of internal shearing resistance phi [deg]; :attr:`friction_angle` in radians.
    shear_modulus : float
        Shear deformation modulus K [m] (eq. 4.1).
    mu_x : float
        Longitudinal motion-resistance coefficient [-] (eq. 4.18).
    mu_y : float
        Lateral resistance coefficient [-] (eq. 4.19).
    """

    cohesion: float = quantity("Pa", "apparent cohesion c of the floor (eq. 4.1)",
                               ge=0.0, le=1e6, usual=(0.0, 1e5))
    friction_angle_deg: float = quantity("deg", "angle of internal shearing resistance phi "
                                                "(eq. 4.1)", ge=0.0, lt=90.0,
                                         usual=(0.0, 50.0))
    shear_modulus: float = quantity("m", "shear deformation modulus K (eq. 4.1)",
                                    ge=1e-4, le=1.0, usual=(1e-3, 0.3))
    mu_x: float = quantity("-", "longitudinal motion-resistance coefficient (eq. 4.18)",
                           ge=0.0, le=1.0, usual=(0.0, 0.3))
    mu_y: float = quantity("-", "lateral resistance coefficient (eq. 4.19)",
                           ge=0.0, le=2.0, usual=(0.0, 1.0))

    @property
    def friction_angle(self) -> float:
        """Angle of internal shearing resistance phi [rad]."""
        return math.radians(self.friction_angle_deg)


@declared
class MBCParams(_Table):
    """One Mobile Bridge Carrier: a skid-steered crawler (eqs. 4.24-4.29).

    Body frame: origin at the geometric centre, x forward, y left.

    Attributes
    ----------
    mass : float
        Mass m [kg].
    yaw_inertia : float
        Yaw moment of inertia I about the CG [kg m^2].
    track_length : float
        Ground contact length l of each track [m], <= ``body_length``.
    track_width : float
        Track width w [m], < ``tread`` (tracks must not overlap).
    tread : float
        Distance B between the track centre lines [m].
    cg_offset_x, cg_offset_y : float
        Longitudinal and lateral CG offsets e_x, e_y from the geometric centre [m] (any sign).
    rear_pin_offset : float
        Distance e_r of the rear pin ("doughnut") behind the centre [m],
        in [0, ``body_length``/2].
    body_length : float
        Footprint length for clearance checks [m].
    body_width : float
        Footprint width for clearance checks [m], >= ``tread + track_width``.
    """

    mass: float = quantity("kg", "mass m", ge=10.0, le=1e6, usual=(1e3, 2e5))
    yaw_inertia: float = quantity("kg m^2", "yaw moment of inertia I about the CG",
                                  ge=1.0, le=1e8, usual=(1e3, 1e7))
    track_length: float = quantity("m", "ground contact length l of each track",
                                   ge=0.1, le=30.0, usual=(1.0, 10.0))
    track_width: float = quantity("m", "track width w", ge=0.01, le=5.0, usual=(0.1, 1.5))
    tread: float = quantity("m", "distance B between the track centre lines",
                            ge=0.1, le=10.0, usual=(1.0, 5.0))
    cg_offset_x: float = quantity("m", "longitudinal CG offset e_x from the geometric centre",
                                  ge=-10.0, le=10.0, usual=(-1.0, 1.0))
    cg_offset_y: float = quantity("m", "lateral CG offset e_y from the geometric centre",
                                  ge=-5.0, le=5.0, usual=(-0.5, 0.5))
    rear_pin_offset: float = quantity("m", "distance e_r of the rear pin behind the centre",
                                      ge=0.0, le=20.0)
    body_length: float = quantity("m", "footprint length (clearance)", ge=0.5, le=40.0,
                                  usual=(3.0, 20.0))
    body_width: float = quantity("m", "footprint width (clearance)", ge=0.2, le=10.0,
                                 usual=(1.5, 5.0))

    @model_validator(mode="after")
    def _geometry(self) -> MBCParams:
        if self.track_width >= self.tread:
            raise RuleError(("track_width", "tread"),
                            f"tracks overlap: track_width {self.track_width:g} m must be < "
                            f"tread {self.tread:g} m")
        if self.body_width < self.tread + self.track_width:
            raise RuleError(("body_width", "tread", "track_width"),
                            f"the body is narrower than its tracks: body_width "
                            f"{self.body_width:g} m must be >= tread + track_width = "
                            f"{self.tread + self.track_width:g} m")
        if self.track_length > self.body_length:
            raise RuleError(("track_length", "body_length"),
                            f"track_length {self.track_length:g} m must be <= "
                            f"body_length {self.body_length:g} m")
        if self.rear_pin_offset > self.body_length / 2:
            raise RuleError(("rear_pin_offset", "body_length"),
                            f"rear pin beyond the body: rear_pin_offset "
                            f"{self.rear_pin_offset:g} m must be <= body_length/2 = "
                            f"{self.body_length / 2:g} m")
        return self


@declared
class PigParams(_Table):
    """Piggyback bridge conveyor: rigid bar from the rear pin of MBC i to the dolly of MBC i+1.

    Attributes
    ----------
    mass : float
        Mass [kg] (centre of mass at the midpoint).
    yaw_inertia : float
        Yaw moment of inertia about its centre [kg m^2].
    length : float
        Pin-to-dolly length L [m].
    width : float
        Width for clearance checks [m].
    """

    mass: float = quantity("kg", "mass (centre of mass at the midpoint)", ge=1.0, le=1e6,
                           usual=(100.0, 1e5))
    yaw_inertia: float = quantity("kg m^2", "yaw moment of inertia about its centre",
                                  ge=0.1, le=1e8, usual=(100.0, 1e7))
    length: float = quantity("m", "pin-to-dolly length L", ge=0.5, le=60.0, usual=(3.0, 25.0))
    width: float = quantity("m", "width (clearance)", ge=0.05, le=5.0, usual=(0.3, 3.0))


@declared
class DollyParams(_Table):
    """Dolly sliding along the axis of an MBC, and its end-zone friction (sec. 4.4).

    Attributes
    ----------
    mass : float
        Mass [kg].
    yaw_inertia : float
        Yaw moment of inertia [kg m^2].
    travel_min, travel_max : float
        Travel limits of the dolly position e_D ahead of the MBC centre [m],
        ``travel_min < travel_max`` (both within the body, checked by :class:`ModelParams`).
    friction : float
        Sliding friction coefficient mu away from the limits [-].
    end_zone_width : float
        Width of the zone at each travel limit in which friction rises [m],
        ``< (travel_max - travel_min) / 2``.
    end_zone_friction : float
        Peak friction coefficient at a travel limit [-], >= ``friction``.
    """

    mass: float = quantity("kg", "mass", ge=0.1, le=1e5, usual=(10.0, 1e4))
    yaw_inertia: float = quantity("kg m^2", "yaw moment of inertia", ge=1e-3, le=1e6,
                                  usual=(1.0, 1e4))
    travel_min: float = quantity("m", "rear travel limit of e_D (ahead of the MBC centre)",
                                 ge=-20.0, le=20.0)
    travel_max: float = quantity("m", "front travel limit of e_D (ahead of the MBC centre)",
                                 ge=-20.0, le=20.0)
    friction: float = quantity("-", "sliding friction coefficient mu away from the limits",
                               ge=0.0, le=2.0, usual=(0.0, 0.5))
    end_zone_width: float = quantity("m", "width of the end zone at each travel limit "
                                          "(sec. 4.4)", ge=1e-3, le=10.0)
    end_zone_friction: float = quantity("-", "peak friction coefficient at a travel limit",
                                        ge=0.0, le=20.0)

    @model_validator(mode="after")
    def _travel(self) -> DollyParams:
        if self.travel_min >= self.travel_max:
            raise RuleError(("travel_min", "travel_max"),
                            f"travel range is empty: travel_min {self.travel_min:g} m must be < "
                            f"travel_max {self.travel_max:g} m")
        half_range = (self.travel_max - self.travel_min) / 2
        if self.end_zone_width >= half_range:
            raise RuleError("end_zone_width",
                            f"end zones overlap: end_zone_width {self.end_zone_width:g} m must "
                            f"be < half the travel range {half_range:g} m")
        if self.end_zone_friction < self.friction:
            raise RuleError(("end_zone_friction", "friction"),
                            f"end_zone_friction {self.end_zone_friction:g} [-] must be >= "
                            f"friction {self.friction:g} [-] (friction rises towards the "
                            f"limits)")
        return self


@declared
class SmoothingParams(_Table):
    """Scales of the smooth sign/abs approximations (see ``smooth.py``).

    Attributes
    ----------
    velocity : float
        Velocity scale of the smoothed sliding directions of the tracks on the floor
        (traction, resistances) [m/s].
    force : float
        Force scale of smoothed normal-force signs/magnitudes [N].
    dolly_velocity : float
        Velocity scale of the smoothed sliding direction of the dollies on their MBCs [m/s].
        A smoothed Coulomb friction acts below this speed like a viscous damper, so a
        dolly under a force below its Coulomb capacity creeps at about
        ``dolly_velocity * force / capacity``; this scale is therefore much smaller than the
        track one (an extension of the DESIGN.md schema, see README; default 1e-4 m/s).
    """

    velocity: float = quantity("m/s", "velocity scale of the smoothed track sliding "
                                      "directions", ge=1e-6, le=1.0, usual=(1e-4, 0.1))
    force: float = quantity("N", "force scale of the smoothed normal-force signs",
                            ge=1e-3, le=1e5, usual=(1.0, 1e4))
    dolly_velocity: float = quantity("m/s", "velocity scale of the smoothed dolly sliding "
                                            "direction", ge=1e-7, le=1.0, usual=(1e-6, 0.5),
                                     added=1e-4)


@declared
class FormulationParams(_Table):
    """How the contacts are formulated: the seed's equations, or the relaxed (well-conditioned)
    formulation of the same physics (``docs/formulation.md``). Every shipped model file selects
    ``"relaxed"``; a file without the table is the seed's (files of the published schema keep
    their meaning).

    ``"seed"``: quasi-static track slip (4.12-4.17), the lateral resistance and turning moment
    with the smoothed Coulomb sign (4.19-4.22) and the dollies' smoothed Coulomb friction
    (sec. 4.3-4.4). ``"relaxed"`` adds states after the 6N plant states whose fixed points are
    those equations: a slip state per track relaxing over ``relaxation_length``, a lateral
    compliance in series with the lateral friction (time constant ``lateral_time``) and an
    elasto-plastic bristle per dolly (``rail_stiffness``, ``rail_damping``, ``breakaway``).

    Attributes
    ----------
    name : {"seed", "relaxed"}
        The formulation.
    relaxation_length : float or None
        Relaxation length of the track slip [m]; None: 2/3 of each track's contact length
        (the Galerkin projection of the shear transport along the contact).
    slip_damping_time : float
        Damping of the track-soil shear [s]: the traction is evaluated at the slip
        ``s + slip_damping_time ds/dt`` (a viscous element in parallel with the shear
        stiffness; without it the mass-on-shear-compliance mode is almost undamped).
    lateral_time : float
        Time constant of the lateral compliance [s].
    rail_stiffness : float
        Stiffness of a dolly's mounting on its rail along the MBC axis [N/m].
    rail_damping : float
        Damping of that mounting [N s/m].
    breakaway : float
        Deflection below which a dolly's bristle is purely elastic, as a fraction of its
        sliding deflection [-].
    """

    name: Literal["seed", "relaxed"] = choice("contact formulation: the seed's equations or "
                                              "the relaxed one", default="seed")
    relaxation_length: float | None = quantity(
        "m", "relaxation length of the track slip (default: 2/3 of the contact length)",
        default=None, ge=0.01, le=50.0, usual=(0.3, 10.0))
    slip_damping_time: float = quantity(
        "s", "damping of the track-soil shear: the traction acts at s + this time x ds/dt",
        default=0.3, ge=0.0, le=10.0, usual=(0.0, 1.0))
    lateral_time: float = quantity("s", "time constant of the lateral contact compliance",
                                   default=0.05, ge=1e-4, le=10.0, usual=(0.005, 0.5))
    rail_stiffness: float = quantity("N/m", "stiffness of a dolly's mounting on its rail",
                                     default=5e5, ge=1e3, le=1e10, usual=(1e4, 1e8))
    rail_damping: float = quantity("N s/m", "damping of a dolly's mounting on its rail",
                                   default=5e4, ge=0.0, le=1e9)
    breakaway: float = quantity("-", "elastic part of a dolly bristle's sliding deflection",
                                default=0.3, ge=0.0, le=0.95)


