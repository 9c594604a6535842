"""Model parameters: frozen, declared dataclasses (loaded from files by ``model_file.py``).

The leaf tables are declared in :mod:`chs_ocp.config.tables` and offered here with
:class:`ModelParams`, which assembles them.

One dataclass per table of a model file (schema in ``DESIGN.md``; loading, terrain presets and
dotted-key overrides in :mod:`chs_ocp.config.model_file`)::

    TerrainParams     [terrain]   c, phi, K, mu_x, mu_y        (eqs. 4.1, 4.18, 4.19)
    MBCParams         [mbc]       one MBC                       (eqs. 4.24-4.29)
    PigParams         [pig]       piggyback conveyor            (eqs. 4.30-4.41)
    DollyParams       [dolly]     dolly and its end zones       (sec. 4.4)
    SmoothingParams   [smoothing] scales of the smooth sign/abs
    FormulationParams [formulation] the seed's contact equations or the relaxed ones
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
from typing import Any

from pydantic import model_validator

from chs_ocp.config.declare import ParameterError, RuleError, declared, integer, option, table
from chs_ocp.config.tables import (
    DollyParams,
    FormulationParams,
    MBCParams,
    PigParams,
    SmoothingParams,
    TerrainParams,
)

__all__ = [
    "GRAVITY",
    "MAX_MBC",
    "SPEED_MAX",
    "DollyParams",
    "FormulationParams",
    "MBCParams",
    "ModelParams",
    "ParameterError",
    "PigParams",
    "SmoothingParams",
    "TerrainParams",
]

GRAVITY = 9.80665
"""Standard gravity [m/s^2]."""


MAX_MBC = 32
"""Most MBCs in a train (a limit that keeps the symbolic model and its solvers within memory
and time; the chain benchmarks go to 32; commercial systems have up to about six)."""

SPEED_MAX = 5.0
"""Largest track or path speed any input may ask for [m/s] (18 km/h; MBCs run at about
1 m/s)."""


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
    n_mbc: int = integer("number of MBCs N", ge=1, le=MAX_MBC, usual=(1, 8))
    tail: bool = option("true: the last pig rides a dolly on a fixed belt tailpiece")
    terrain: TerrainParams = table("floor parameters")
    mbcs: tuple[MBCParams, ...] = table("one MBC per entry, in train order")
    pig: PigParams = table("pig parameters (all pigs equal)")
    dolly: DollyParams = table("dolly parameters (all dollies equal)")
    smoothing: SmoothingParams = table("smoothing scales")
    formulation: FormulationParams = table("contact formulation",
                                           default_factory=FormulationParams)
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
        if (self.formulation.name == "relaxed" and dolly.friction == 0.0
                and dolly.end_zone_friction > 0.0):
            raise RuleError(("formulation.name", "dolly.friction"),
                            "the relaxed formulation's dolly bristle needs friction > 0 where "
                            "end_zone_friction > 0 (its sliding deflection mu (|N| + W) / "
                            "rail_stiffness would vanish between the end zones); a "
                            "frictionless dolly has friction = end_zone_friction = 0")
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
            Keys ``name, n_mbc, tail, terrain, mbc, [mbc_overrides], pig, dolly, smoothing,
            formulation``.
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
        data["formulation"] = {k: v for k, v in self.formulation.to_dict().items()
                               if v is not None}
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

