"""Declarations of the tables of a scenario file (``problems/*.toml``), and the file itself.

One pydantic model per table (types, units, defaults, plausible and usual ranges, a
description; see :mod:`chs_ocp.config.declare`) and :class:`ScenarioFile`, the whole file
with its cross-table rules; :func:`chs_ocp.runs.scenario.load_scenario` validates a file
against it and builds the :class:`chs_ocp.runs.scenario.Scenario` (its path by
:func:`build_path`). The JSON Schema of
scenario files is generated from :class:`ScenarioFile` (``chs-ocp schema scenario``).
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    field_validator,
    model_validator,
)

from chs_ocp.config.declare import (
    TABLE_CONFIG,
    RuleError,
    choice,
    integer,
    option,
    quantity,
    table,
)
from chs_ocp.config.model_file import Overrides
from chs_ocp.config.params import MAX_MBC
from chs_ocp.mine.feasibility import FeasibilityOptions
from chs_ocp.mine.layout import COUNT_KEYS, MineLayout, MineTable, path_entry_to_crosscut
from chs_ocp.mine.path import Path as MinePath
from chs_ocp.mine.path import Straight, Turn, place_train
from chs_ocp.mpc.table import MpcTable
from chs_ocp.ocp.options import OcpOptions
from chs_ocp.physics.model import Model
from chs_ocp.runs.sweep_table import SweepTable, plain_name
from chs_ocp.sim.simulate import DEFAULT_DT, Method

__all__ = [
    "MAX_STEPS",
    "ControlKnot",
    "CrosscutPathTable",
    "InitialSpec",
    "LinearizeSpec",
    "RunKind",
    "ScenarioFile",
    "SegmentPathTable",
    "SimulateSpec",
    "StraightTable",
    "TurnTable",
    "build_path",
]

MAX_STEPS = 1_000_000
"""Most output intervals of a simulation (``t_final / dt``): a limit on memory and time."""

_CONFIG = ConfigDict(**TABLE_CONFIG, frozen=True)
_SPEED_LIMIT = 5.0  # [m/s] track speeds and path speeds of a crawler train (18 km/h)
_LENGTH = 1e5  # [m] positions and distances in a mine panel (100 km)


class RunKind(StrEnum):
    """What ``chs-ocp run`` does with a scenario."""

    SIMULATE = "simulate"
    OCP = "ocp"
    MPC = "mpc"
    LINEARIZE = "linearize"
    FEASIBILITY = "feasibility"


class InitialSpec(BaseModel):
    """The initial placement: a straight train with MBC 1 in front (``Model.initial_state``),
    or laid along the path (``s_head``)."""

    model_config = _CONFIG

    x: float = quantity("m", "centre of MBC 1, x", default=0.0, ge=-_LENGTH, le=_LENGTH)
    y: float = quantity("m", "centre of MBC 1, y", default=0.0, ge=-_LENGTH, le=_LENGTH)
    theta_deg: float = quantity("deg", "heading of the train", default=0.0, ge=-720.0,
                                le=720.0, usual=(-360.0, 360.0))
    speed: float = quantity("m/s", "common forward speed", default=0.0, ge=0.0,
                            le=_SPEED_LIMIT, usual=(0.0, 1.5))
    e_d: float | None = quantity("m", "dolly position on MBCs 2..N (default: mid travel)",
                                 default=None, ge=-20.0, le=20.0)
    s_head: float | None = quantity("m", "progress of MBC 1 along the [path]: lays the train "
                                         "along it (instead of x, y, theta_deg, e_d)",
                                    default=None, ge=0.0, le=_LENGTH)

    @model_validator(mode="after")
    def _one_placement(self) -> InitialSpec:
        if self.s_head is not None:
            placed = [k for k in ("x", "y", "theta_deg", "e_d") if k in self.model_fields_set]
            if placed:
                raise RuleError((placed[0], "s_head"),
                                f"initial.{placed[0]} and initial.s_head cannot both be given "
                                f"(the path places the train)")
        return self

    def state(self, model: Model, path: MinePath | None = None) -> np.ndarray:
        """The initial state (nx,) of ``model``.

        With ``s_head`` the train is laid along ``path`` (``chs_ocp.mine.path.place_train``:
        every MBC centre on the path, dollies mid-travel), otherwise straight from ``x, y,
        theta_deg`` (``Model.initial_state``).

        Raises
        ------
        ValueError
            If ``e_d`` is outside the model's dolly travel, or the train cannot be placed on
            the path (a tail model, a path too tightly curved); ``s_head`` without a path.
        """
        if self.s_head is not None:
            if path is None:
                raise ValueError("s_head needs a [path]")
            return place_train(model, path, self.s_head, self.speed)
        return model.initial_state(x=self.x, y=self.y, theta=math.radians(self.theta_deg),
                                   speed=self.speed, e_d=self.e_d)


class SimulateSpec(BaseModel):
    """Options of an open-loop simulation."""

    model_config = _CONFIG

    t_final: float = quantity("s", "final time", gt=0.0, le=1e6, usual=(0.0, 3600.0))
    dt: float = quantity("s", "control and output interval", default=DEFAULT_DT, ge=1e-4,
                         le=10.0)
    method: Method | None = choice("integration method (default: cvodes)", default=None)

    @model_validator(mode="after")
    def _steps(self) -> SimulateSpec:
        if self.t_final / self.dt > MAX_STEPS:
            raise RuleError(("dt", "t_final"),
                            f"too many steps: t_final / dt = {self.t_final / self.dt:.3g} > "
                            f"{MAX_STEPS:g} (raise dt or shorten t_final)")
        return self


def _inf(value: Any) -> Any:
    """``"inf"``, ``"+inf"`` and TOML's ``inf`` or ``-inf`` as ``math.inf`` (straight either
    way)."""
    if isinstance(value, str) and value.strip().lower() in ("inf", "+inf"):
        return math.inf
    if isinstance(value, float) and math.isinf(value):
        return math.inf
    return value


class LinearizeSpec(BaseModel):
    """The trim to linearize about (``chs_ocp.control.linearize``)."""

    model_config = _CONFIG

    speed: float = quantity("m/s", "path speed of the trim", gt=0.0, le=_SPEED_LIMIT,
                            usual=(0.05, 1.5))
    radius: Annotated[float, BeforeValidator(
        _inf, json_schema_input_type=float | Literal["inf", "+inf"])] = quantity(
        "m", "signed turn radius of the trim, positive left; inf, -inf (or \"inf\"): "
             "straight",
        default=math.inf, allow_inf=True)
    dt: float = quantity("s", "sample time of the zero-order-hold model", default=DEFAULT_DT,
                         ge=1e-4, le=10.0)

    @model_validator(mode="after")
    def _radius(self) -> LinearizeSpec:
        if not math.isinf(self.radius) and not 1.0 <= abs(self.radius) <= 1e6:
            raise RuleError("radius", f"must be inf (straight) or 1 <= |radius| <= 1e+06 [m], "
                                      f"got {self.radius:g}")
        return self


_TrackSpeed = Annotated[float, Field(strict=True, ge=-_SPEED_LIMIT, le=_SPEED_LIMIT)]


class ControlKnot(BaseModel):
    """One knot of the track-speed schedule."""

    model_config = _CONFIG

    t: float = quantity("s", "time of the knot (the first at 0, strictly increasing)",
                        ge=0.0, le=1e6)
    VtR: tuple[_TrackSpeed, ...] = Field(
        strict=False, min_length=1, max_length=MAX_MBC, json_schema_extra={"unit": "m/s"},
        description="right track speeds relative to the hull, one per MBC")
    VtL: tuple[_TrackSpeed, ...] = Field(
        strict=False, min_length=1, max_length=MAX_MBC, json_schema_extra={"unit": "m/s"},
        description="left track speeds relative to the hull, one per MBC")

    def row(self) -> np.ndarray:
        """Input vector ``[VtR_1, VtL_1, VtR_2, ...]`` (2N,) [m/s]."""
        return np.column_stack((self.VtR, self.VtL)).ravel()


class CrosscutPathTable(BaseModel):
    """A path from an entry into a crosscut of the ``[mine]``
    (:func:`chs_ocp.mine.layout.path_entry_to_crosscut`)."""

    model_config = _CONFIG

    entry: int = integer("entry travelled (1-based)", ge=1, le=50)
    crosscut: int = integer("crosscut turned into (1-based)", ge=1, le=200)
    side: Literal["left", "right"] = choice("turn direction", default="left")
    approach: float = quantity("m", "straight along the entry before the turn", default=40.0,
                               gt=0.0, le=1e4)
    exit: float = quantity("m", "straight along the crosscut after the turn", default=30.0,
                           gt=0.0, le=1e4)
    radius: float = quantity("m", "radius of the turn's arc", default=12.0, ge=0.5, le=1e4)
    transition_length: float = quantity("m", "clothoid length at each end of the turn",
                                        default=4.0, gt=0.0, le=1e3)


class StraightTable(BaseModel):
    """A straight segment."""

    model_config = _CONFIG

    kind: Literal["straight"] = choice("segment kind")
    length: float = quantity("m", "length", gt=0.0, le=1e4)


class TurnTable(BaseModel):
    """A turn segment: clothoid, arc, clothoid (:class:`chs_ocp.mine.path.Turn`)."""

    model_config = _CONFIG

    kind: Literal["turn"] = choice("segment kind")
    angle_deg: float = quantity("deg", "heading change, positive left", ge=-360.0, le=360.0)
    radius: float = quantity("m", "radius of the arc", ge=0.5, le=1e4)
    transition_length: float = quantity("m", "clothoid length at each end", gt=0.0, le=1e3)


_Segment = Annotated[StraightTable | TurnTable, Field(discriminator="kind")]


class SegmentPathTable(BaseModel):
    """A path from a start pose through ``[[path.segments]]``."""

    model_config = _CONFIG

    start: tuple[Annotated[float, Field(strict=True, ge=-_LENGTH, le=_LENGTH)],
                 Annotated[float, Field(strict=True, ge=-_LENGTH, le=_LENGTH)],
                 Annotated[float, Field(strict=True, ge=-720.0, le=720.0)]] = Field(
        strict=False, json_schema_extra={"unit": "m, m, deg"},
        description="start pose [x, y, heading_deg]")
    segments: list[_Segment] = Field(min_length=1, max_length=1000,
                                     description="straights and turns, in order")

    @model_validator(mode="before")
    @classmethod
    def _one_form(cls, data: Any) -> Any:
        """Keys of the other form (an entry into a crosscut) are an error of their own."""
        other = [k for k in data if k in CrosscutPathTable.model_fields] \
            if isinstance(data, dict) else []
        if other:
            raise RuleError(other[0], "cannot be combined with path.start and path.segments "
                                      "(a [path] is either entry and crosscut or start and "
                                      "segments)")
        return data


def _path_form(value: Any) -> str:
    """Which form of ``[path]`` a raw table is."""
    if isinstance(value, dict) and ("start" in value or "segments" in value):
        return "start_and_segments"
    return "entry_to_crosscut"


PathTable = Annotated[Annotated[CrosscutPathTable, Tag("entry_to_crosscut")]
                      | Annotated[SegmentPathTable, Tag("start_and_segments")],
                      Discriminator(_path_form)]
"""``[path]``: either of its two forms (chosen by the presence of ``start``/``segments``)."""


def build_path(table: CrosscutPathTable | SegmentPathTable, mine: MineLayout | None) -> MinePath:
    """The path of a validated ``[path]`` table.

    Raises
    ------
    chs_ocp.config.declare.RuleError
        The geometry does not work (a turn into the solid coal, clothoids longer than the
        turn), naming the dotted keys of the file involved, the one the error is about first.
    """
    if isinstance(table, CrosscutPathTable):
        if mine is None:  # ScenarioFile requires it
            raise RuleError("path.entry", "a path from an entry into a crosscut needs a [mine] "
                                          "table")
        try:
            return path_entry_to_crosscut(mine, table.entry, table.crosscut, table.side,
                                          table.approach, table.exit, table.radius,
                                          table.transition_length)
        except ValueError as exc:
            keys = ("path.side", "path.entry") if "solid coal" in str(exc) else tuple(
                "mine.crosscut_angle_deg" if name == "angle_deg" else f"path.{name}"
                for name in _turn_fields(exc))
            raise RuleError(keys, str(exc)) from exc
    segments: list[Straight | Turn] = []
    for i, seg in enumerate(table.segments):
        if seg.kind == "straight":
            segments.append(Straight(seg.length))
            continue
        try:
            segments.append(Turn(seg.angle_deg, seg.radius, seg.transition_length))
        except ValueError as exc:
            raise RuleError(tuple(f"path.segments[{i}].{name}" for name in _turn_fields(exc)),
                            str(exc)) from exc
    x, y, heading = table.start
    return MinePath.from_segments((x, y, math.radians(heading)), segments)


def _turn_fields(exc: ValueError) -> tuple[str, ...]:
    """The fields of a :class:`chs_ocp.mine.path.Turn` that its error is about, the one it
    names first (``"Turn.transition_length: must be <= |angle| radius ..."`` is about all
    three)."""
    name = str(exc).split(":")[0].removeprefix("Turn.")
    if name == "transition_length":
        return ("transition_length", "radius", "angle_deg")
    return (name,) if name == "radius" else ("angle_deg",)


class ScenarioFile(BaseModel):
    """A scenario file: what to run, on which model, from where (``problems/README.md``)."""

    model_config = _CONFIG

    name: str = option("plain name (letters, digits, '_', '-', '.'); default output "
                       "directory results/<name>/")
    description: str = option("free text", default="")
    model: str = option("model file, relative to the scenario file")
    run: RunKind = choice("what `chs-ocp run` does")
    model_overrides: Overrides = table("dotted model keys over the model file (nested "
                                            "tables are flattened)", default_factory=dict)
    plant_overrides: Overrides = table("dotted model keys for the simulated plant only "
                                            "(a controller keeps the model file's)",
                                            default_factory=dict)
    initial: InitialSpec = table("initial placement", default_factory=InitialSpec)
    simulate: SimulateSpec | None = table("options of run = 'simulate'", default=None)
    controls: list[ControlKnot] | None = Field(
        None, min_length=1, max_length=100_000,
        description="knots of the track-speed schedule (run = 'simulate')")
    mine: MineTable | None = table("the room-and-pillar layout (every key required)",
                                   default=None)
    path: PathTable | None = table("the path to follow", default=None)
    linearize: LinearizeSpec | None = table("options of run = 'linearize'", default=None)
    ocp: OcpOptions | None = table("options of run = 'ocp'", default=None)
    mpc: MpcTable | None = table("options of run = 'mpc'", default=None)
    feasibility: FeasibilityOptions | None = table("the turn of run = 'feasibility'",
                                                   default=None)
    sweep: SweepTable | None = table("what `chs-ocp sweep` varies (other runs ignore it)",
                                     default=None)

    _plain_name = field_validator("name")(plain_name)

    @model_validator(mode="after")
    def _tables_the_run_needs(self) -> ScenarioFile:
        needs = {RunKind.SIMULATE: ("simulate", "controls"), RunKind.LINEARIZE: ("linearize",),
                 RunKind.MPC: ("mpc",), RunKind.OCP: ("ocp",),
                 RunKind.FEASIBILITY: ("feasibility", "mine")}[self.run]
        for key in needs:
            if getattr(self, key) is None:
                raise RuleError(key, f"missing key (required when run = '{self.run.value}')")
        if self.initial.s_head is not None and self.path is None:
            raise RuleError("initial.s_head", "needs a [path] table to place the train on")
        if isinstance(self.path, CrosscutPathTable):
            if self.mine is None:
                raise RuleError("path.entry", "a path from an entry into a crosscut needs a "
                                              "[mine] table")
            for key, counter in COUNT_KEYS.items():
                limit = getattr(self.mine, counter)
                if getattr(self.path, key) > limit:
                    raise RuleError((f"path.{key}", f"mine.{counter}"),
                                    f"path.{key} must be in 1..mine.{counter} = {limit}, got "
                                    f"{getattr(self.path, key)}")
        self._check_controls()
        return self

    def _check_controls(self) -> None:
        knots = self.controls or []
        for i, knot in enumerate(knots):
            for side in ("VtR", "VtL"):
                n = len(getattr(knot, side))
                if n != len(knots[0].VtR):
                    raise RuleError(f"controls[{i}].{side}",
                                    f"has {n} values, expected {len(knots[0].VtR)} (one per "
                                    f"MBC, as in controls[0].VtR)")
            if i == 0 and knot.t != 0.0:
                raise RuleError("controls[0].t", f"the first knot must be at t = 0 s, got "
                                                 f"{knot.t!r}")
            if i and knot.t <= knots[i - 1].t:
                raise RuleError(f"controls[{i}].t", f"knot times must increase strictly [s], "
                                                    f"got {knot.t!r} after {knots[i - 1].t!r}")
