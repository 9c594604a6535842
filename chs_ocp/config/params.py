"""Model parameters: frozen, validated dataclasses (loaded from files by ``model_file.py``).

One dataclass per table of a model file (schema in ``DESIGN.md``; loading, terrain presets and
dotted-key overrides in :mod:`chs_ocp.config.model_file`)::

    TerrainParams     [terrain]   c, phi, K, mu_x, mu_y        (eqs. 4.1, 4.18, 4.19)
    MBCParams         [mbc]       one MBC                       (eqs. 4.24-4.29)
    PigParams         [pig]       piggyback conveyor            (eqs. 4.30-4.41)
    DollyParams       [dolly]     dolly and its end zones       (sec. 4.4)
    SmoothingParams   [smoothing] scales of the smooth sign/abs
    ModelParams       the whole train: the above, ``n_mbc``, ``tail``, one MBCParams per MBC

Every value is SI; angles are in radians in the dataclasses (degrees in files, ``_deg``
suffix). Each dataclass validates itself in ``__post_init__`` (a :class:`ParameterError`,
a ``ValueError`` naming the field and its unit).

Geometric admissibility rules (checked by :class:`MBCParams`, :class:`DollyParams` and
:class:`ModelParams`):

- tracks must not overlap: ``track_width < tread``;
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
import numbers
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

__all__ = [
    "GRAVITY",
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

# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------


class ParameterError(ValueError):
    """Invalid value of a parameter dataclass field (raised by ``__post_init__``).

    The message names the class, the field and its unit, e.g.
    ``"TerrainParams.mu_y: must be >= 0 [-], got -0.1"``.

    Attributes
    ----------
    fields : tuple of str
        Field(s) involved, the first being the one reported (cross-field rules list more).
    detail : str
        What is wrong, with the unit.
    """

    def __init__(self, owner: str, fields: str | tuple[str, ...], detail: str) -> None:
        self.fields = (fields,) if isinstance(fields, str) else tuple(fields)
        self.detail = detail
        super().__init__(f"{owner}.{self.fields[0]}: {detail}")


# --------------------------------------------------------------------------------------------
# field validation helpers (data over code: each field carries its unit and rule)
# --------------------------------------------------------------------------------------------

_RULES = {
    "pos": (lambda v: v > 0.0, "must be > 0"),
    "nonneg": (lambda v: v >= 0.0, "must be >= 0"),
    "real": (lambda v: True, ""),
    "angle": (lambda v: 0.0 <= v < math.pi / 2, "must be in [0, pi/2)"),
}


def _param(unit: str, rule: str) -> Any:
    """Dataclass field carrying its unit and validation rule as metadata."""
    return field(metadata={"unit": unit, "rule": rule})


def _is_number(value: object) -> bool:
    """True for real numbers (int, float, numpy scalars), False for bools and the rest."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _fmt(value: object) -> str:
    return repr(value) if isinstance(value, str) else f"{value}"


def _check_number(owner: str, name: str, value: object, unit: str) -> float:
    """Return ``value`` as a finite float or raise a ``ParameterError``."""
    if not _is_number(value):
        raise ParameterError(
            owner, name, f"must be a number [{unit}], got {type(value).__name__} {_fmt(value)}"
        )
    number = float(value)  # type: ignore[arg-type]
    if not math.isfinite(number):
        raise ParameterError(owner, name, f"must be finite [{unit}], got {number}")
    return number


class _Params:
    """Mixin: generic field validation, ``replace`` and ``to_dict`` for the leaf dataclasses."""

    def _validate_fields(self) -> None:
        owner = type(self).__name__
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            unit, rule = f.metadata["unit"], f.metadata["rule"]
            value = _check_number(owner, f.name, getattr(self, f.name), unit)
            ok, text = _RULES[rule]
            if not ok(value):
                raise ParameterError(owner, f.name, f"{text} [{unit}], got {value:g}")
            object.__setattr__(self, f.name, value)  # ints -> floats (frozen dataclass)

    def _fail(self, fields: str | tuple[str, ...], detail: str) -> None:
        raise ParameterError(type(self).__name__, fields, detail)

    def replace(self, **changes: Any) -> Self:
        """Return a copy with ``changes`` applied (validated again), see ``dataclasses.replace``."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, float]:
        """Return the table as in a model file (SI units, file key names)."""
        return dataclasses.asdict(self)  # type: ignore[call-overload]


def _deg_from_rad(angle: float) -> float:
    """Degrees of ``angle`` [rad], chosen so that ``math.radians`` gives ``angle`` back."""
    deg = math.degrees(angle)
    for candidate in (round(deg, 9), deg, math.nextafter(deg, math.inf),
                      math.nextafter(deg, -math.inf)):
        if math.radians(candidate) == angle:
            return candidate
    return deg


# --------------------------------------------------------------------------------------------
# parameter dataclasses
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TerrainParams(_Params):
    """Floor (terrain) parameters of the track-soil model (eqs. 4.1, 4.18, 4.19).

    Attributes
    ----------
    cohesion : float
        Apparent cohesion c [Pa], >= 0 (file key ``cohesion``).
    friction_angle : float
        Angle of internal shearing resistance phi [rad], in [0, pi/2)
        (file key ``friction_angle_deg``, in degrees).
    shear_modulus : float
        Shear deformation modulus K [m], > 0 (eq. 4.1).
    mu_x : float
        Longitudinal motion-resistance coefficient [-], >= 0 (eq. 4.18).
    mu_y : float
        Lateral resistance coefficient [-], >= 0 (eq. 4.19).
    """

    cohesion: float = _param("Pa", "nonneg")
    friction_angle: float = _param("rad", "angle")
    shear_modulus: float = _param("m", "pos")
    mu_x: float = _param("-", "nonneg")
    mu_y: float = _param("-", "nonneg")

    FILE_KEYS: ClassVar[tuple[str, ...]] = (
        "cohesion", "friction_angle_deg", "shear_modulus", "mu_x", "mu_y",
    )

    def __post_init__(self) -> None:
        self._validate_fields()

    @property
    def friction_angle_deg(self) -> float:
        """Angle of internal shearing resistance phi [deg]."""
        return _deg_from_rad(self.friction_angle)

    def to_dict(self) -> dict[str, float]:
        """Return the ``[terrain]`` table as in a model file (phi in degrees)."""
        return {
            "cohesion": self.cohesion,
            "friction_angle_deg": self.friction_angle_deg,
            "shear_modulus": self.shear_modulus,
            "mu_x": self.mu_x,
            "mu_y": self.mu_y,
        }


@dataclass(frozen=True)
class MBCParams(_Params):
    """One Mobile Bridge Carrier: a skid-steered crawler (eqs. 4.24-4.29).

    Body frame: origin at the geometric centre, x forward, y left.

    Attributes
    ----------
    mass : float
        Mass m [kg], > 0.
    yaw_inertia : float
        Yaw moment of inertia I about the CG [kg m^2], > 0.
    track_length : float
        Ground contact length l of each track [m], > 0, <= ``body_length``.
    track_width : float
        Track width w [m], > 0, < ``tread`` (tracks must not overlap).
    tread : float
        Distance B between the track centre lines [m], > 0.
    cg_offset_x : float
        Longitudinal CG offset e_x from the geometric centre [m] (any sign).
    cg_offset_y : float
        Lateral CG offset e_y from the geometric centre [m] (any sign).
    rear_pin_offset : float
        Distance e_r of the rear pin ("doughnut") behind the centre [m],
        in [0, ``body_length``/2].
    body_length : float
        Footprint length for clearance checks [m], > 0.
    body_width : float
        Footprint width for clearance checks [m], > 0.
    """

    mass: float = _param("kg", "pos")
    yaw_inertia: float = _param("kg m^2", "pos")
    track_length: float = _param("m", "pos")
    track_width: float = _param("m", "pos")
    tread: float = _param("m", "pos")
    cg_offset_x: float = _param("m", "real")
    cg_offset_y: float = _param("m", "real")
    rear_pin_offset: float = _param("m", "nonneg")
    body_length: float = _param("m", "pos")
    body_width: float = _param("m", "pos")

    def __post_init__(self) -> None:
        self._validate_fields()
        if self.track_width >= self.tread:
            self._fail(("track_width", "tread"),
                       f"tracks overlap: track_width {self.track_width:g} m must be < "
                       f"tread {self.tread:g} m")
        if self.track_length > self.body_length:
            self._fail(("track_length", "body_length"),
                       f"track_length {self.track_length:g} m must be <= "
                       f"body_length {self.body_length:g} m")
        if self.rear_pin_offset > self.body_length / 2:
            self._fail(("rear_pin_offset", "body_length"),
                       f"rear pin beyond the body: rear_pin_offset {self.rear_pin_offset:g} m "
                       f"must be <= body_length/2 = {self.body_length / 2:g} m")


@dataclass(frozen=True)
class PigParams(_Params):
    """Piggyback bridge conveyor: rigid bar from the rear pin of MBC i to the dolly of MBC i+1.

    Attributes
    ----------
    mass : float
        Mass [kg], > 0 (centre of mass at the midpoint).
    yaw_inertia : float
        Yaw moment of inertia about its centre [kg m^2], > 0.
    length : float
        Pin-to-dolly length L [m], > 0.
    width : float
        Width for clearance checks [m], > 0.
    """

    mass: float = _param("kg", "pos")
    yaw_inertia: float = _param("kg m^2", "pos")
    length: float = _param("m", "pos")
    width: float = _param("m", "pos")

    def __post_init__(self) -> None:
        self._validate_fields()


@dataclass(frozen=True)
class DollyParams(_Params):
    """Dolly sliding along the axis of an MBC, and its end-zone friction (sec. 4.4).

    Attributes
    ----------
    mass : float
        Mass [kg], > 0.
    yaw_inertia : float
        Yaw moment of inertia [kg m^2], > 0.
    travel_min, travel_max : float
        Travel limits of the dolly position e_D ahead of the MBC centre [m],
        ``travel_min < travel_max`` (both within the body, checked by :class:`ModelParams`).
    friction : float
        Sliding friction coefficient mu away from the limits [-], >= 0.
    end_zone_width : float
        Width of the zone at each travel limit in which friction rises [m],
        ``0 < end_zone_width < (travel_max - travel_min) / 2``.
    end_zone_friction : float
        Peak friction coefficient at a travel limit [-], >= ``friction``.
    """

    mass: float = _param("kg", "pos")
    yaw_inertia: float = _param("kg m^2", "pos")
    travel_min: float = _param("m", "real")
    travel_max: float = _param("m", "real")
    friction: float = _param("-", "nonneg")
    end_zone_width: float = _param("m", "pos")
    end_zone_friction: float = _param("-", "nonneg")

    def __post_init__(self) -> None:
        self._validate_fields()
        if self.travel_min >= self.travel_max:
            self._fail(("travel_min", "travel_max"),
                       f"travel range is empty: travel_min {self.travel_min:g} m must be < "
                       f"travel_max {self.travel_max:g} m")
        half_range = (self.travel_max - self.travel_min) / 2
        if self.end_zone_width >= half_range:
            self._fail("end_zone_width",
                       f"end zones overlap: end_zone_width {self.end_zone_width:g} m must be < "
                       f"half the travel range {half_range:g} m")
        if self.end_zone_friction < self.friction:
            self._fail(("end_zone_friction", "friction"),
                       f"end_zone_friction {self.end_zone_friction:g} [-] must be >= "
                       f"friction {self.friction:g} [-] (friction rises towards the limits)")


@dataclass(frozen=True)
class SmoothingParams(_Params):
    """Scales of the smooth sign/abs approximations (see ``smooth.py``).

    Attributes
    ----------
    velocity : float
        Velocity scale of the smoothed sliding directions of the tracks on the floor
        (traction, resistances) [m/s], > 0.
    force : float
        Force scale of smoothed normal-force signs/magnitudes [N], > 0.
    dolly_velocity : float
        Velocity scale of the smoothed sliding direction of the dollies on their MBCs [m/s],
        > 0. A smoothed Coulomb friction acts below this speed like a viscous damper, so a
        dolly under a force below its Coulomb capacity creeps at about
        ``dolly_velocity * force / capacity``; this scale is therefore much smaller than the
        track one (an extension of the DESIGN.md schema, see README).
    """

    velocity: float = _param("m/s", "pos")
    force: float = _param("N", "pos")
    dolly_velocity: float = _param("m/s", "pos")

    def __post_init__(self) -> None:
        self._validate_fields()


@dataclass(frozen=True)
class ModelParams:
    """All parameters of a CHS train on one floor.

    Frozen and hashable (usable as a cache key for built CasADi functions).

    Attributes
    ----------
    name : str
        Human-readable model name.
    n_mbc : int
        Number of MBCs N, >= 1.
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

    name: str
    n_mbc: int
    tail: bool
    terrain: TerrainParams
    mbcs: tuple[MBCParams, ...]
    pig: PigParams
    dolly: DollyParams
    smoothing: SmoothingParams
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        fail = self._fail
        if not isinstance(self.name, str):
            fail("name", f"must be a string, got {type(self.name).__name__}")
        if isinstance(self.n_mbc, bool) or not isinstance(self.n_mbc, numbers.Integral):
            fail("n_mbc", f"must be an integer [-], got {type(self.n_mbc).__name__} "
                          f"{_fmt(self.n_mbc)}")
        object.__setattr__(self, "n_mbc", int(self.n_mbc))
        if self.n_mbc < 1:
            fail("n_mbc", f"must be >= 1 [-], got {self.n_mbc}")
        if not isinstance(self.tail, bool):
            fail("tail", f"must be a boolean, got {type(self.tail).__name__}")
        for name, cls in (("terrain", TerrainParams), ("pig", PigParams),
                          ("dolly", DollyParams), ("smoothing", SmoothingParams)):
            if not isinstance(getattr(self, name), cls):
                fail(name, f"must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        if not isinstance(self.source, str):
            fail("source", f"must be a string, got {type(self.source).__name__}")
        mbcs = tuple(self.mbcs)
        object.__setattr__(self, "mbcs", mbcs)
        if len(mbcs) != self.n_mbc or not all(isinstance(m, MBCParams) for m in mbcs):
            fail("mbcs", f"must be {self.n_mbc} MBCParams (one per MBC), got {len(mbcs)} items")

        dolly = self.dolly
        for k, mbc in enumerate(mbcs, start=1):
            half = mbc.body_length / 2
            if dolly.travel_max > half:
                fail(("dolly.travel_max", "mbc.body_length"),
                     f"dolly beyond the body of MBC {k}: travel_max {dolly.travel_max:g} m must "
                     f"be <= body_length/2 = {half:g} m")
            if dolly.travel_min < -half:
                fail(("dolly.travel_min", "mbc.body_length"),
                     f"dolly beyond the body of MBC {k}: travel_min {dolly.travel_min:g} m must "
                     f"be >= -body_length/2 = {-half:g} m")
        for k in range(self.n_mbc - 1):
            front, rear = mbcs[k], mbcs[k + 1]
            gap = front.rear_pin_offset + self.pig.length + dolly.travel_min
            needed = (front.body_length + rear.body_length) / 2
            if gap < needed:
                fail(("pig.length", "mbc.rear_pin_offset", "dolly.travel_min", "mbc.body_length"),
                     f"pig cannot reach: with the dolly at travel_min, MBC {k + 1} and MBC {k + 2} "
                     f"overlap (centre distance rear_pin_offset + pig.length + travel_min = "
                     f"{gap:g} m < {needed:g} m, the mean body length)")

    def _fail(self, key: str | tuple[str, ...], detail: str) -> None:
        raise ParameterError("ModelParams", key, detail)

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

