"""Scenario files (``problems/*.toml``): schema, loading and validation (running: ``runs.py``).

A scenario names a model file, the initial placement of the train, a track-speed schedule and
what to run. Schema (SI units, angles in degrees with a ``_deg`` suffix)::

    name = "open_loop_turn"               # required; letters, digits, "_", "-", "."; default
                                          # output directory results/<name>/
    description = "..."                   # optional
    model = "../models/chs_3mbc.toml"     # required; relative to the scenario file
    run = "simulate"                      # required: simulate | ocp | mpc | linearize

    [model_overrides]                     # optional; dotted model keys, as load_model's
    "terrain.mu_y" = 0.6                  # overrides (a nested table is flattened to them)

    [plant_overrides]                     # optional; the same, for the simulated plant only
    "terrain.mu_y" = 0.35                 # (as --set model.terrain.mu_y=0.35): a controller
                                          # keeps the model file's values

    [initial]                             # optional; every key optional
    x = 0.0                               # centre of MBC 1 [m]           (default 0)
    y = 0.0                               #                               (default 0)
    theta_deg = 0.0                       # heading of the train [deg]    (default 0)
    speed = 0.0                           # common forward speed [m/s]    (default 0)
    e_d = 2.0                             # dolly position on MBC 2..N [m] (default: mid travel)

    [simulate]                            # required when run = "simulate"
    t_final = 60.0                        # [s], > 0
    dt = 0.05                             # control and output interval [s] (default 0.05)
    method = "cvodes"                     # optional: cvodes | idas | rk4 | collocation

    [[controls]]                          # required when run = "simulate": knots of the
    t = 0.0                               # track-speed schedule; t [s] strictly increasing,
    VtR = [0.6, 0.6, 0.6]                 # the first at 0; VtR, VtL [m/s] one value per MBC
    VtL = [0.6, 0.6, 0.6]                 # (track speed relative to the hull)

Optional tables (full schema in ``problems/README.md``): ``[mine]`` (every key of
:class:`chs_ocp.mine.layout.MineLayout`, read by :func:`chs_ocp.mine.layout.layout_from_dict`);
``[path]``,
either ``entry, crosscut[, side, approach, exit, radius, transition_length]`` (needs
``[mine]``; :func:`chs_ocp.mine.layout.path_entry_to_crosscut`) or ``start = [x, y, heading_deg]``
with
``[[path.segments]]`` (``kind = "straight"``: ``length``; ``kind = "turn"``: ``angle_deg,
radius, transition_length``); ``[initial] s_head`` (instead of ``x, y, theta_deg, e_d``: the
train laid along the path by :func:`chs_ocp.mine.path.place_train`); ``[linearize]`` (``speed``,
``radius`` a number or ``"inf"``, ``dt``; required when ``run = "linearize"``); ``[ocp]`` and
``[mpc]`` (required when ``run = "mpc"``), kept as raw tables (:attr:`Scenario.ocp`,
:attr:`Scenario.mpc`) for ``chs_ocp.runs.ocp`` and ``chs_ocp.runs.mpc``.

The schedule is linear in time between knots and constant after the last knot. The simulator
holds the input constant on every interval ``[t_k, t_{k+1})``; :meth:`Scenario.controls_array`
samples the schedule at the interval **midpoints**, i.e. each row is the mean of the linear
schedule over its interval when no knot falls inside it (a knot inside an interval is
resolved to within ``dt``).

``--set`` overrides (:func:`load_scenario` ``sets``): a key starting with ``model.`` is a model
override (``model.terrain.mu_y = 0.6``, applied over ``[model_overrides]``); any other key
addresses the scenario as if written in the file (``simulate.t_final = 30``,
``initial.theta_deg = 90``, ``model = "other.toml"`` relative to the scenario file, or a whole
``controls`` array). Array elements cannot be addressed one by one.

Every problem is reported as a :class:`ScenarioError` naming the file (``"<file> (--set)"`` for
values set by ``sets``) and the dotted key: unknown keys, missing keys, wrong types, bad values.
Errors in the model file or its overrides are :class:`chs_ocp.config.model_file.ModelFileError`
naming
the model file (``"<model file> (override)"`` for overrides).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from chs_ocp.config.errors import InputFileError, read_toml
from chs_ocp.mine.layout import MineError, MineLayout, layout_from_dict, path_entry_to_crosscut
from chs_ocp.mine.path import Path as MinePath
from chs_ocp.mine.path import Straight, Turn, place_train
from chs_ocp.physics.model import Model, load_model
from chs_ocp.sim.simulate import DEFAULT_DT, Method, time_grid

__all__ = [
    "ControlKnot",
    "InitialSpec",
    "LinearizeSpec",
    "RunKind",
    "Scenario",
    "ScenarioError",
    "SimulateSpec",
    "load_scenario",
]

MODEL_PREFIX = "model."
"""Prefix of ``--set`` keys that are model overrides."""

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


class ScenarioError(InputFileError):
    """A scenario file (or a ``--set`` override of it) is invalid.

    The source is the scenario file, ``"<file> (--set)"`` for a value set by an override; the
    key is dotted (``""`` for whole-file problems such as bad TOML); see
    :class:`chs_ocp.config.errors.InputFileError`.
    """


class RunKind(StrEnum):
    """What ``chs-ocp run`` does with a scenario."""

    SIMULATE = "simulate"
    OCP = "ocp"
    MPC = "mpc"
    LINEARIZE = "linearize"


@dataclass(frozen=True)
class InitialSpec:
    """Initial placement: a straight train, MBC 1 in front (``Model.initial_state``).

    Attributes
    ----------
    x, y : float
        Centre of MBC 1 [m].
    theta_deg : float
        Heading of the train [deg].
    speed : float
        Common forward speed [m/s].
    e_d : float or None
        Dolly position on MBCs 2..N [m]; None: middle of the travel range.
    s_head : float or None
        Progress of MBC 1's centre along the scenario's path [m]; given instead of ``x, y,
        theta_deg`` (and ``e_d``) it lays the train along the path.
    """

    x: float = 0.0
    y: float = 0.0
    theta_deg: float = 0.0
    speed: float = 0.0
    e_d: float | None = None
    s_head: float | None = None

    def state(self, model: Model, path: MinePath | None = None) -> np.ndarray:
        """The initial state (6N,) of ``model``.

        With ``s_head`` the train is laid along ``path`` (``chs_ocp.mine.path.place_train``: every
        MBC centre on the path, dollies mid-travel), otherwise straight from ``x, y,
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
        return model.initial_state(
            x=self.x, y=self.y, theta=math.radians(self.theta_deg), speed=self.speed, e_d=self.e_d
        )


@dataclass(frozen=True)
class SimulateSpec:
    """Options of an open-loop simulation.

    Attributes
    ----------
    t_final : float
        Final time [s], > 0.
    dt : float
        Control and output interval [s], > 0.
    method : Method or None
        Integration method; None: the simulator's default (cvodes).
    """

    t_final: float
    dt: float = DEFAULT_DT
    method: Method | None = None


@dataclass(frozen=True)
class LinearizeSpec:
    """Options of ``run = "linearize"`` (``chs_ocp.control.linearize.run_linearize``).

    Attributes
    ----------
    speed : float
        Path speed of the trim [m/s].
    radius : float
        Signed turn radius of the trim [m], ``inf`` for straight running (positive: left).
    dt : float
        Sample time of the zero-order-hold model [s], > 0.
    """

    speed: float
    radius: float = math.inf
    dt: float = DEFAULT_DT


@dataclass(frozen=True)
class ControlKnot:
    """One knot of the track-speed schedule.

    Attributes
    ----------
    t : float
        Time [s].
    VtR, VtL : tuple of float
        Right and left track speeds relative to the hull, one per MBC [m/s].
    """

    t: float
    VtR: tuple[float, ...]
    VtL: tuple[float, ...]

    def row(self) -> np.ndarray:
        """Input vector ``[VtR_1, VtL_1, VtR_2, ...]`` (2N,) [m/s]."""
        return np.column_stack((self.VtR, self.VtL)).ravel()


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file (schema in the module docstring).

    Attributes
    ----------
    name, description : str
        Name (used for the default output directory) and free text.
    model_file : Path
        Model file, resolved against the scenario's folder.
    run : RunKind
        What ``chs-ocp run`` does.
    model_overrides : dict of str to object
        Dotted model keys (``[model_overrides]`` then the ``model.`` ``--set`` keys).
    initial : InitialSpec
        Initial placement.
    simulate : SimulateSpec or None
        Simulation options (required when ``run`` is ``"simulate"``).
    controls : tuple of ControlKnot
        Track-speed schedule (required when ``run`` is ``"simulate"``).
    source : Path
        The scenario file.
    sets : dict of str to object
        The ``--set`` overrides that were applied (for provenance).
    mine : MineLayout or None
        The ``[mine]`` table (``chs_ocp.mine.layout.layout_from_dict``).
    path : chs_ocp.mine.path.Path or None
        The ``[path]``: from an entry into a crosscut of ``mine``
        (``chs_ocp.mine.layout.path_entry_to_crosscut``) or from a start pose and segments.
    path_table : dict or None
        The validated ``[path]`` table as written (for :meth:`to_dict`).
    linearize : LinearizeSpec or None
        Options of ``run = "linearize"``.
    ocp : mapping or None
        The raw ``[ocp]`` table (validated by ``chs_ocp.runs.ocp``).
    mpc : mapping or None
        The raw ``[mpc]`` table (validated by ``chs_ocp.runs.mpc``).
    file_model_overrides : dict of str to object
        The ``[model_overrides]`` of the file alone, without the ``model.`` ``--set`` keys:
        the NMPC's own (nominal) model, while the plant takes :attr:`model_overrides`.
    """

    name: str
    description: str
    model_file: Path
    run: RunKind
    model_overrides: dict[str, object]
    initial: InitialSpec
    simulate: SimulateSpec | None
    controls: tuple[ControlKnot, ...]
    source: Path
    sets: dict[str, object] = field(default_factory=dict)
    mine: MineLayout | None = None
    path: MinePath | None = None
    path_table: dict[str, Any] | None = None
    linearize: LinearizeSpec | None = None
    ocp: Mapping[str, Any] | None = None
    mpc: Mapping[str, Any] | None = None
    file_model_overrides: dict[str, object] = field(default_factory=dict)

    def error(self, key: str, detail: str) -> ScenarioError:
        """A :class:`ScenarioError` naming this scenario's file (or ``--set``) and ``key``."""
        return _error(str(self.source), list(self.sets), key, detail)

    def load_model(self) -> Model:
        """Load the scenario's model with its overrides (``chs_ocp.physics.model.load_model``).

        Raises
        ------
        chs_ocp.config.model_file.ModelFileError
            Invalid model file or override.
        FileNotFoundError
            Missing model file or terrain preset.
        """
        return load_model(self.model_file, overrides=self.model_overrides)

    def load_nominal_model(self) -> Model:
        """The model file with the file's ``[model_overrides]`` only (no ``--set model.*``)."""
        return load_model(self.model_file, overrides=self.file_model_overrides)

    def controls_array(self, dt: float, t_final: float, nu: int) -> np.ndarray:
        """The schedule sampled at the midpoints of the simulator's intervals.

        Parameters
        ----------
        dt, t_final : float
            Interval and final time [s], as passed to ``simulate`` (grid of :func:`time_grid`).
        nu : int
            Input dimension 2N of the model.

        Returns
        -------
        numpy.ndarray, shape (n_steps, nu)
            Row ``k`` is held on ``[t_k, t_{k+1})``; columns ``VtR_1, VtL_1, VtR_2, ...`` [m/s].

        Raises
        ------
        ScenarioError
            If the schedule has no knots or does not have one speed per MBC of the model.
        """
        if not self.controls:
            raise self.error("controls", "no track-speed schedule given")
        n_mbc = len(self.controls[0].VtR)
        if 2 * n_mbc != nu:
            raise self.error(
                "controls[0].VtR", f"has {n_mbc} value(s), the model has {nu // 2} MBC(s)"
            )
        grid = time_grid(t_final, dt)
        mid = 0.5 * (grid[:-1] + grid[1:])
        times = np.array([knot.t for knot in self.controls])
        rows = np.vstack([knot.row() for knot in self.controls])
        return np.column_stack([np.interp(mid, times, rows[:, j]) for j in range(nu)])

    def to_dict(self) -> dict[str, Any]:
        """The validated scenario as a JSON-able dict (same keys as the file, plus provenance).

        Returns
        -------
        dict
            ``name, description, model (resolved path), run, model_overrides, initial,
            simulate, controls, source, sets``.
        """
        sim = self.simulate
        return {
            "name": self.name,
            "description": self.description,
            "model": str(self.model_file),
            "run": self.run.value,
            "model_overrides": dict(self.model_overrides),
            "initial": {
                "x": self.initial.x,
                "y": self.initial.y,
                "theta_deg": self.initial.theta_deg,
                "speed": self.initial.speed,
                "e_d": self.initial.e_d,
                "s_head": self.initial.s_head,
            },
            "simulate": None
            if sim is None
            else {
                "t_final": sim.t_final,
                "dt": sim.dt,
                "method": None if sim.method is None else sim.method.value,
            },
            "controls": [
                {"t": k.t, "VtR": list(k.VtR), "VtL": list(k.VtL)} for k in self.controls
            ],
            "source": str(self.source),
            "sets": dict(self.sets),
            "mine": None if self.mine is None else self.mine.to_dict(),
            "path": None if self.path_table is None else dict(self.path_table),
            "linearize": None if self.linearize is None else {
                "speed": self.linearize.speed,
                "radius": "inf" if math.isinf(self.linearize.radius) else self.linearize.radius,
                "dt": self.linearize.dt,
            },
            "ocp": None if self.ocp is None else dict(self.ocp),
            "mpc": None if self.mpc is None else dict(self.mpc),
        }


# --------------------------------------------------------------------------------------------
# loading and validation
# --------------------------------------------------------------------------------------------

_TOP_KEYS = ("name", "description", "model", "run", "model_overrides", "plant_overrides",
             "initial", "simulate", "controls", "mine", "path", "linearize", "ocp", "mpc")
_INITIAL_KEYS = ("x", "y", "theta_deg", "speed", "e_d", "s_head")
_PATH_ENTRY_KEYS = ("entry", "crosscut", "side", "approach", "exit", "radius",
                    "transition_length")
_PATH_SEGMENT_KEYS = ("start", "segments")
_SEGMENT_KEYS = {"straight": ("kind", "length"),
                 "turn": ("kind", "angle_deg", "radius", "transition_length")}
_LINEARIZE_KEYS = ("speed", "radius", "dt")
_SIMULATE_KEYS = ("t_final", "dt", "method")
_KNOT_KEYS = ("t", "VtR", "VtL")


class _Reader:
    """Typed access to the raw scenario dictionary, with errors naming file and key."""

    def __init__(self, source: str, set_keys: Sequence[str]) -> None:
        self.source = source
        self.set_keys = tuple(set_keys)

    def error(self, key: str, detail: str) -> ScenarioError:
        """A :class:`ScenarioError` for ``key``, attributed to ``--set`` if it came from one."""
        return _error(self.source, self.set_keys, key, detail)

    def table(self, data: Any, key: str, allowed: Sequence[str] | None = None) -> dict[str, Any]:
        """``data`` as a table with only ``allowed`` keys (any keys if None)."""
        if not isinstance(data, dict):
            raise self.error(key, f"must be a table, got {type(data).__name__}")
        for name in data:
            if allowed is not None and name not in allowed:
                raise self.error(
                    _join(key, name), f"unknown key; known keys: {', '.join(allowed)}"
                )
        return data

    def value(self, table: dict[str, Any], prefix: str, name: str, kind: Callable, *,
              default: Any = ..., **rules: Any) -> Any:
        """``table[name]`` checked by ``kind`` (:meth:`string`, :meth:`number`, ...)."""
        key = _join(prefix, name)
        if name not in table:
            if default is ...:
                raise self.error(key, "missing key")
            return default
        return kind(table[name], key, **rules)

    def string(self, value: Any, key: str) -> str:
        """A string."""
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {type(value).__name__} {value!r}")
        return value

    def number(self, value: Any, key: str, *, positive: bool = False, minimum: float | None = None,
               unit: str = "") -> float:
        """A finite real number (ints accepted, bools not), optionally > 0 or >= minimum."""
        unit_text = f" [{unit}]" if unit else ""
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(
                key, f"must be a number{unit_text}, got {type(value).__name__} {value!r}"
            )
        if not math.isfinite(value):
            raise self.error(key, f"must be finite{unit_text}, got {value!r}")
        if positive and value <= 0:
            raise self.error(key, f"must be > 0{unit_text}, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum:g}{unit_text}, got {value!r}")
        return float(value)

    def numbers(self, value: Any, key: str, *, unit: str) -> tuple[float, ...]:
        """A non-empty array of finite numbers."""
        if not isinstance(value, list) or not value:
            raise self.error(
                key, f"must be a non-empty array of numbers [{unit}] (one per MBC), got {value!r}"
            )
        return tuple(self.number(v, f"{key}[{i}]", unit=unit) for i, v in enumerate(value))

    def choice(self, value: Any, key: str, *, enum: type[StrEnum]) -> StrEnum:
        """One of the values of ``enum``."""
        allowed = ", ".join(repr(m.value) for m in enum)
        if not isinstance(value, str) or value not in {m.value for m in enum}:
            raise self.error(key, f"must be one of {allowed}, got {value!r}")
        return enum(value)


def _error(source: str, set_keys: Sequence[str], key: str, detail: str) -> ScenarioError:
    """A :class:`ScenarioError` for ``key``; the source is ``"<file> (--set)"`` if ``key`` is,
    lies inside or contains a key of ``set_keys``."""
    def related(s: str) -> bool:
        return key == s or key.startswith((f"{s}.", f"{s}[")) or s.startswith(f"{key}.")

    from_set = any(related(s) for s in set_keys)
    return ScenarioError(f"{source} (--set)" if from_set else source, key, detail)


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def flatten_table(table: Mapping[str, Any], prefix: str = "") -> dict[str, object]:
    """Nested tables to dotted keys: ``{"terrain": {"mu_y": 0.6}}`` -> ``{"terrain.mu_y": 0.6}``."""
    flat: dict[str, object] = {}
    for name, value in table.items():
        key = _join(prefix, name)
        if isinstance(value, dict):
            flat.update(flatten_table(value, key))
        else:
            flat[key] = value
    return flat


def _apply_set(data: dict[str, Any], key: str, value: object, reader: _Reader) -> None:
    """Set the dotted ``key`` of the raw scenario ``data`` to ``value`` (tables are created)."""
    parts = key.split(".")
    if not all(parts):
        raise reader.error(key, "is not a valid dotted key")
    if parts[0] not in _TOP_KEYS:
        raise reader.error(
            key, f"unknown key; known keys: {', '.join(_TOP_KEYS)} (or model.<model key>)"
        )
    node = data
    for depth, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if isinstance(child, list):
            raise reader.error(
                ".".join(parts[: depth + 1]), "is an array: --set can only replace it as a whole"
            )
        if not isinstance(child, dict):
            raise reader.error(".".join(parts[: depth + 1]), "is not a table")
        node = child
    node[parts[-1]] = value


def load_scenario(path: str | os.PathLike, sets: Mapping[str, object] | None = None) -> Scenario:
    """Load and validate a scenario file.

    Parameters
    ----------
    path : str or os.PathLike
        Scenario TOML file (schema in the module docstring).
    sets : mapping, optional
        ``--set`` overrides, dotted key -> value (already parsed, e.g. a float): ``model.*``
        keys are model overrides, the others replace scenario values before validation.

    Returns
    -------
    Scenario

    Raises
    ------
    FileNotFoundError
        If the scenario file does not exist.
    ScenarioError
        Invalid TOML, unknown/missing keys, wrong types or values, a missing model file; the
        message names the file and the dotted key.

    Examples
    --------
    >>> s = load_scenario("problems/mbc_turn.toml", sets={"simulate.t_final": 5.0})
    >>> s.simulate.t_final
    5.0
    """
    file = Path(path)
    source = os.fspath(path)
    data = read_toml(file, ScenarioError)
    sets = dict(sets or {})
    scenario_sets = {k: v for k, v in sets.items() if not k.startswith(MODEL_PREFIX)}
    model_sets = {k[len(MODEL_PREFIX):]: v for k, v in sets.items() if k.startswith(MODEL_PREFIX)}
    reader = _Reader(source, list(scenario_sets))
    for key, value in scenario_sets.items():
        _apply_set(data, key, value, reader)

    top = reader.table(data, "", _TOP_KEYS)
    name = reader.value(top, "", "name", reader.string)
    if not _NAME.fullmatch(name):
        raise reader.error(
            "name", f"must be a plain name (letters, digits, '_', '-', '.'), got {name!r}"
        )
    model_file = Path(os.path.normpath(file.parent / reader.value(top, "", "model",
                                                                  reader.string)))
    if not model_file.is_file():
        raise reader.error("model", f"model file not found: {model_file}")
    run = reader.value(top, "", "run", reader.choice, enum=RunKind)
    file_overrides = flatten_table(reader.value(top, "", "model_overrides", reader.table,
                                           default={}))
    plant_overrides = flatten_table(reader.value(top, "", "plant_overrides", reader.table,
                                            default={}))
    overrides = {**file_overrides, **plant_overrides, **model_sets}

    mine = None
    if "mine" in top:
        try:
            mine = layout_from_dict(top["mine"], source, prefix="mine")
        except MineError as exc:
            raise reader.error(exc.key, exc.detail) from exc
    path, path_table = (None, None) if "path" not in top else _read_path(reader, top["path"],
                                                                         mine)
    initial_table = reader.table(top.get("initial", {}), "initial", _INITIAL_KEYS)
    if "s_head" in initial_table:
        placed = [k for k in ("x", "y", "theta_deg", "e_d") if k in initial_table]
        if placed:
            raise reader.error(f"initial.{placed[0]}", "cannot be given with initial.s_head "
                                                       "(the path places the train)")
        if path is None:
            raise reader.error("initial.s_head", "needs a [path] table to place the train on")
    length = {"unit": "m"}
    initial = InitialSpec(
        x=reader.value(initial_table, "initial", "x", reader.number, default=0.0, **length),
        y=reader.value(initial_table, "initial", "y", reader.number, default=0.0, **length),
        theta_deg=reader.value(initial_table, "initial", "theta_deg", reader.number,
                               default=0.0, unit="deg"),
        speed=reader.value(initial_table, "initial", "speed", reader.number, default=0.0,
                           unit="m/s"),
        e_d=reader.value(initial_table, "initial", "e_d", reader.number, default=None, **length),
        s_head=reader.value(initial_table, "initial", "s_head", reader.number, default=None,
                            **length),
    )
    linearize = None
    if run is RunKind.LINEARIZE and "linearize" not in top:
        raise reader.error("linearize", "missing key (required when run = 'linearize')")
    if "linearize" in top:
        linearize = _read_linearize(reader, top["linearize"])
    ocp = None if "ocp" not in top else reader.table(top["ocp"], "ocp")
    mpc = None if "mpc" not in top else reader.table(top["mpc"], "mpc")
    if run is RunKind.MPC and mpc is None:
        raise reader.error("mpc", "missing key (required when run = 'mpc')")

    simulate_spec = None
    controls: tuple[ControlKnot, ...] = ()
    if run is RunKind.SIMULATE:
        for key in ("simulate", "controls"):
            if key not in top:
                raise reader.error(key, "missing key (required when run = 'simulate')")
    if "simulate" in top:
        sim = reader.value(top, "", "simulate", reader.table, allowed=_SIMULATE_KEYS)
        simulate_spec = SimulateSpec(
            t_final=reader.value(sim, "simulate", "t_final", reader.number, positive=True,
                                 unit="s"),
            dt=reader.value(sim, "simulate", "dt", reader.number, default=DEFAULT_DT,
                            positive=True, unit="s"),
            method=reader.value(sim, "simulate", "method", reader.choice, default=None,
                                enum=Method),
        )
    if "controls" in top:
        controls = _read_controls(reader, top["controls"])

    return Scenario(
        name=name,
        description=reader.value(top, "", "description", reader.string, default=""),
        model_file=model_file,
        run=run,
        model_overrides=overrides,
        initial=initial,
        simulate=simulate_spec,
        controls=controls,
        source=file,
        sets=sets,
        mine=mine,
        path=path,
        path_table=path_table,
        linearize=linearize,
        ocp=ocp,
        mpc=mpc,
        file_model_overrides=file_overrides,
    )


def _read_controls(reader: _Reader, raw: Any) -> tuple[ControlKnot, ...]:
    """Validate the ``[[controls]]`` array of knots."""
    if not isinstance(raw, list) or not raw:
        raise reader.error("controls", "must be a non-empty array of tables ([[controls]])")
    knots = []
    for i, item in enumerate(raw):
        key = f"controls[{i}]"
        table = reader.table(item, key, _KNOT_KEYS)
        knot = ControlKnot(
            t=reader.value(table, key, "t", reader.number, minimum=0.0, unit="s"),
            VtR=reader.value(table, key, "VtR", reader.numbers, unit="m/s"),
            VtL=reader.value(table, key, "VtL", reader.numbers, unit="m/s"),
        )
        n_mbc = len(knots[0].VtR) if knots else len(knot.VtR)
        for side in ("VtR", "VtL"):
            if len(getattr(knot, side)) != n_mbc:
                raise reader.error(
                    f"{key}.{side}",
                    f"has {len(getattr(knot, side))} values, expected {n_mbc} (one per MBC, "
                    f"as in controls[0].VtR)",
                )
        if i == 0 and knot.t != 0.0:
            raise reader.error(f"{key}.t", f"the first knot must be at t = 0 s, got {knot.t!r}")
        if knots and knot.t <= knots[-1].t:
            raise reader.error(
                f"{key}.t",
                f"knot times must increase strictly [s], got {knot.t!r} after {knots[-1].t!r}",
            )
        knots.append(knot)
    return tuple(knots)


def _read_linearize(reader: _Reader, raw: Any) -> LinearizeSpec:
    """Validate the ``[linearize]`` table."""
    table = reader.table(raw, "linearize", _LINEARIZE_KEYS)
    radius = table.get("radius", math.inf)
    if isinstance(radius, str) and radius.strip().lower() in ("inf", "+inf"):
        radius = math.inf
    elif isinstance(radius, int | float) and not isinstance(radius, bool) and math.isinf(radius):
        radius = math.inf
    else:
        radius = reader.number(radius, "linearize.radius", unit="m")
        if radius == 0.0:
            raise reader.error("linearize.radius", "must be non-zero [m] (inf: straight)")
    return LinearizeSpec(
        speed=reader.value(table, "linearize", "speed", reader.number, positive=True,
                           unit="m/s"),
        radius=radius,
        dt=reader.value(table, "linearize", "dt", reader.number, default=DEFAULT_DT,
                        positive=True, unit="s"),
    )


def _read_path(reader: _Reader, raw: Any,
               mine: MineLayout | None) -> tuple[MinePath, dict[str, Any]]:
    """Validate the ``[path]`` table: entry-to-crosscut form or start pose plus segments."""
    table = reader.table(raw, "path", (*_PATH_ENTRY_KEYS, *_PATH_SEGMENT_KEYS))
    if "start" in table or "segments" in table:
        other = [k for k in table if k not in _PATH_SEGMENT_KEYS]
        if other:
            raise reader.error(f"path.{other[0]}", "cannot be combined with path.start and "
                                                   "path.segments")
        return _read_segment_path(reader, table), table
    if mine is None:
        raise reader.error("path.entry", "a path from an entry into a crosscut needs a [mine] "
                                         "table")
    if not table:
        raise reader.error("path", "give entry and crosscut (a turn into a crosscut of the "
                                   "mine) or start and segments")
    counts = {}
    for key, limit in (("entry", mine.n_entries), ("crosscut", mine.n_crosscuts)):
        value = reader.value(table, "path", key, lambda v, k: v)
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= limit:
            raise reader.error(f"path.{key}", f"must be an integer in 1..{limit} (the mine's "
                                              f"{key}s), got {value!r}")
        counts[key] = value
    side = reader.value(table, "path", "side", reader.string, default="left")
    if side not in ("left", "right"):
        raise reader.error("path.side", f"must be 'left' or 'right', got {side!r}")
    lengths = {key: reader.value(table, "path", key, reader.number, positive=True, unit="m",
                                 default=default)
               for key, default in (("approach", 40.0), ("exit", 30.0), ("radius", 12.0),
                                    ("transition_length", 4.0))}
    try:
        path = path_entry_to_crosscut(mine, counts["entry"], counts["crosscut"], side,
                                      **lengths)
    except ValueError as exc:
        key = "path.side" if "solid coal" in str(exc) else "path.transition_length"
        raise reader.error(key, str(exc)) from exc
    return path, table


def _read_segment_path(reader: _Reader, table: dict[str, Any]) -> MinePath:
    """``start = [x, y, heading_deg]`` and ``[[path.segments]]`` to a path."""
    start = reader.value(table, "path", "start", reader.numbers, unit="m, m, deg")
    if len(start) != 3:
        raise reader.error("path.start", f"must be [x, y, heading_deg] [m, m, deg], got "
                                         f"{list(start)!r}")
    raw = reader.value(table, "path", "segments", lambda v, k: v)
    if not isinstance(raw, list) or not raw:
        raise reader.error("path.segments", "must be a non-empty array of tables "
                                            "([[path.segments]])")
    segments: list[Straight | Turn] = []
    for i, item in enumerate(raw):
        key = f"path.segments[{i}]"
        kind = reader.value(reader.table(item, key), key, "kind", reader.string)
        if kind not in _SEGMENT_KEYS:
            raise reader.error(f"{key}.kind", f"must be 'straight' or 'turn', got {kind!r}")
        seg = reader.table(item, key, _SEGMENT_KEYS[kind])
        if kind == "straight":
            segments.append(Straight(reader.value(seg, key, "length", reader.number,
                                                  positive=True, unit="m")))
            continue
        angle = reader.value(seg, key, "angle_deg", reader.number, unit="deg")
        radius = reader.value(seg, key, "radius", reader.number, positive=True, unit="m")
        ramp = reader.value(seg, key, "transition_length", reader.number, positive=True,
                            unit="m")
        try:
            segments.append(Turn(angle, radius, ramp))
        except ValueError as exc:
            name = str(exc).split(":")[0].removeprefix("Turn.")
            field_name = name if name in _SEGMENT_KEYS["turn"] else "angle_deg"
            raise reader.error(f"{key}.{field_name}", str(exc)) from exc
    return MinePath.from_segments((start[0], start[1], math.radians(start[2])), segments)
