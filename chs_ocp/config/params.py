"""Model parameters: frozen, declared dataclasses (loaded from files by ``model_file.py``).

One dataclass per table of a model file (schema in ``DESIGN.md``; loading, terrain presets and
dotted-key overrides in :mod:`chs_ocp.config.model_file`)::

    TerrainParams     [terrain]   c, phi, K, mu_x, mu_y        (eqs. 4.1, 4.18, 4.19)
    MBCParams         [mbc]       one MBC                       (eqs. 4.24-4.29)
    PigParams         [pig]       piggyback conveyor            (eqs. 4.30-4.41)
    DollyParams       [dolly]     dolly and its end zones       (sec. 4.4)
    SmoothingParams   [smoothing] scales of the smooth sign/abs
    ModelParams       the whole train: the above, ``n_mbc``, ``tail``, one MBCParams per MBC

Every value is SI except angles, which are in degrees (``_deg`` suffix) as in the files; the
physics reads them in radians through properties (``TerrainParams.friction_angle``). Each
dataclass is a declaration (:mod:`chs_ocp.config.declare`): every field carries its unit, a
one-line description, its plausible range and its usual range; building one with a bad value
raises a :class:`ParameterError` naming the field and its unit.

Geometric admissibility rules (checked by :class:`MBCParams`, :class:`DollyParams` and
:class:`ModelParams`):

- tracks must not overlap: ``track_width < tread``;
- the footprint covers the tracks: ``body_width >= tread + track_width``;
- the ground contact fits the body: ``track_length <= body_length``;
- the rear pin lies on the body, behind (or at) its centre:
  ``0 <= rear_pin_offset <= body_length / 2``;
- the dolly travels on the body: ``-body_length/2 <= travel_min < travel_max <= body_length/2``;
- the end zones fit the travel: ``0 < end_zone_width < (travel_max - travel_min) / 2`` and the
  end-zone (peak) coefficient is not below the base coefficient;
- **the pig can reach**: in the straight train with every dolly at its rearmost travel
  (``e_D = travel_min``), neighbouring MBC footprints must not overlap. The distance between the
  centres of MBC i and MBC i+1 is then ``rear_pin_offset_i + pig.length + travel_min``, which
  must be at least ``(body_length_i + body_length_{i+1}) / 2`` (``body_length`` when all MBCs
  are equal). A shorter pig would pull the MBCs into each other before the dolly reaches its
  limit.

Lift-off of a track end due to CG offsets or pin loads is a load-dependent check done by the
terrain module, not here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Self

from pydantic import model_validator

from chs_ocp.config.declare import (
    ParameterError,
    RuleError,
    declared,
    integer,
    option,
    quantity,
    table,
)

__all__ = [
    "GRAVITY",
    "MAX_MBC",
    "DollyParams",
    "MBCParams",
    "ModelParams",
    "ParameterError",
    "PigParams",
    "SmoothingParams",
    "TerrainParams",
]

GRAVITY = 9.80665
"""Standard gravity [m/s^2]."""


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


MAX_MBC = 20
"""Most MBCs in a train (a limit that keeps the symbolic model and its solvers within memory
and time; commercial systems have up to about six)."""


@declared
class ModelParams:
    """All parameters of a CHS train on one floor.

    Frozen and hashable (usable as a cache key for built CasADi functions).

    Attributes
    ----------
    name : str
        Human-readable model name.
    n_mbc : int
        Number of MBCs N, in 1..:data:`MAX_MBC`.
    tail : bool
        True if the last pig (pig N) rides a dolly on the fixed belt tailpiece.
    terrain : TerrainParams
        Floor parameters.
    mbcs : tuple of MBCParams
        One entry per MBC, in train order (``len(mbcs) == n_mbc``), after ``[[mbc_overrides]]``.
    pig : PigParams
        Pig parameters (all pigs equal).
    dolly : DollyParams
        Dolly parameters (all dollies equal).
    smoothing : SmoothingParams
        Smoothing scales.
    source : str
        File the parameters were loaded from (``""`` if built in code). Not compared by ``==``
        and not part of :meth:`to_dict`.
    """

    name: str = option("human-readable model name")
    n_mbc: int = integer("number of MBCs N", ge=1, le=MAX_MBC)
    tail: bool = option("true: the last pig rides a dolly on a fixed belt tailpiece")
    terrain: TerrainParams = table("floor parameters")
    mbcs: tuple[MBCParams, ...] = table("one MBC per entry, in train order")
    pig: PigParams = table("pig parameters (all pigs equal)")
    dolly: DollyParams = table("dolly parameters (all dollies equal)")
    smoothing: SmoothingParams = table("smoothing scales")
    source: str = dataclasses.field(default="", compare=False)

    @model_validator(mode="after")
    def _train(self) -> ModelParams:
        mbcs, dolly = self.mbcs, self.dolly
        if len(mbcs) != self.n_mbc:
            raise RuleError("mbcs", f"must be {self.n_mbc} MBCParams (one per MBC), got "
                                    f"{len(mbcs)} items")
        for k, mbc in enumerate(mbcs, start=1):
            half = mbc.body_length / 2
            if dolly.travel_max > half:
                raise RuleError(("dolly.travel_max", "mbc.body_length"),
                                f"dolly beyond the body of MBC {k}: travel_max "
                                f"{dolly.travel_max:g} m must be <= body_length/2 = {half:g} m")
            if dolly.travel_min < -half:
                raise RuleError(("dolly.travel_min", "mbc.body_length"),
                                f"dolly beyond the body of MBC {k}: travel_min "
                                f"{dolly.travel_min:g} m must be >= -body_length/2 = "
                                f"{-half:g} m")
        for k in range(self.n_mbc - 1):
            front, rear = mbcs[k], mbcs[k + 1]
            gap = front.rear_pin_offset + self.pig.length + dolly.travel_min
            needed = (front.body_length + rear.body_length) / 2
            if gap < needed:
                raise RuleError(("pig.length", "mbc.rear_pin_offset", "dolly.travel_min",
                                 "mbc.body_length"),
                                f"pig cannot reach: with the dolly at travel_min, MBC {k + 1} "
                                f"and MBC {k + 2} overlap (centre distance rear_pin_offset + "
                                f"pig.length + travel_min = {gap:g} m < {needed:g} m, the mean "
                                f"body length)")
        return self

    @property
    def n_pig(self) -> int:
        """Number of pigs: ``n_mbc - 1``, plus one if ``tail``."""
        return self.n_mbc - 1 + int(self.tail)

    def to_dict(self) -> dict[str, Any]:
        """Return the parameters as a model-file dictionary.

        JSON-able (and TOML-able), SI units, phi in degrees as in the file, so that
        ``params_from_dict(p.to_dict()) == p``. The ``[mbc]`` table is MBC 1; MBCs that differ
        from it get ``mbc_overrides`` entries with only the differing keys.

        Returns
        -------
        dict
            Keys ``name, n_mbc, tail, terrain, mbc, [mbc_overrides], pig, dolly, smoothing``.
        """
        shared = self.mbcs[0].to_dict()
        overrides = []
        for index, mbc in enumerate(self.mbcs[1:], start=2):
            diff = {k: v for k, v in mbc.to_dict().items() if v != shared[k]}
            if diff:
                overrides.append({"index": index, **diff})
        data: dict[str, Any] = {
            "name": self.name,
            "n_mbc": self.n_mbc,
            "tail": self.tail,
            "terrain": self.terrain.to_dict(),
            "mbc": shared,
        }
        if overrides:
            data["mbc_overrides"] = overrides
        data["pig"] = self.pig.to_dict()
        data["dolly"] = self.dolly.to_dict()
        data["smoothing"] = self.smoothing.to_dict()
        return data

    def replace(self, **changes: Any) -> ModelParams:
        """Return a copy with ``changes`` applied (validated again).

        Convenience over ``dataclasses.replace``: if ``n_mbc`` changes, ``mbcs`` is not given
        and all MBCs are equal, ``mbcs`` is resized to the new ``n_mbc``.

        Parameters
        ----------
        **changes
            New field values, e.g. ``terrain=p.terrain.replace(mu_y=0.6)``.

        Returns
        -------
        ModelParams
        """
        n = changes.get("n_mbc")
        if ("mbcs" not in changes and isinstance(n, int) and not isinstance(n, bool) and n >= 1
                and len(set(self.mbcs)) == 1):
            changes["mbcs"] = (self.mbcs[0],) * n
        return dataclasses.replace(self, **changes)

