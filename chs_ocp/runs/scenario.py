"""Scenario files (``problems/*.toml``): loading, ``--set`` overrides and the :class:`Scenario`.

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
:class:`chs_ocp.mine.layout.MineLayout`, declared as :data:`chs_ocp.mine.layout.MineTable`
and validated with the rest of the file by :class:`ScenarioFile`); ``[path]``, either
``entry, crosscut[, side, approach, exit, radius, transition_length]`` (needs ``[mine]``;
:func:`chs_ocp.mine.layout.path_entry_to_crosscut`) or ``start = [x, y, heading_deg]`` with
``[[path.segments]]`` (``kind = "straight"``: ``length``; ``kind = "turn"``: ``angle_deg,
radius, transition_length``); ``[initial] s_head`` (instead of ``x, y, theta_deg, e_d``: the
train laid along the path by :func:`chs_ocp.mine.path.place_train`); ``[linearize]`` (``speed``,
``radius`` a number, ``inf`` or ``"inf"``, ``dt``; required when ``run = "linearize"``);
``[ocp]`` and ``[mpc]`` (required when ``run`` is ``"ocp"`` or ``"mpc"``; read by
``chs_ocp.runs.ocp`` and ``chs_ocp.runs.mpc``).

The schedule is linear in time between knots and constant after the last knot. The simulator
holds the input constant on every interval ``[t_k, t_{k+1})``; :meth:`Scenario.controls_array`
samples the schedule at the interval **midpoints**, i.e. each row is the mean of the linear
schedule over its interval when no knot falls inside it (a knot inside an interval is
resolved to within ``dt``).

``--set`` overrides (:func:`load_scenario` ``sets``): a key starting with ``model.`` is a model
override (``model.terrain.mu_y = 0.6``, applied over ``[model_overrides]``); any other key
addresses the scenario as if written in the file (``simulate.t_final = 30``,
``initial.theta_deg = 90``, ``model = "other.toml"`` relative to the scenario file, or a whole
``controls`` array). Array elements cannot be addressed one by one. A table that a ``--set``
creates (``ocp.intervals = 100`` in a file without ``[ocp]``) is the ``--set``'s: errors inside
it name ``(--set)``.

The tables are declared in :mod:`chs_ocp.runs.scenario_tables` (:class:`ScenarioFile`, from
which the JSON Schema of scenario files is generated). Every problem is reported as a
:class:`ScenarioError` naming the file (``"<file> (--set)"`` for values set by ``sets``) and
the dotted key: unknown keys, missing keys, wrong types, bad values. A rule between keys
(``path.crosscut`` within ``mine.n_crosscuts``) names the key that a ``--set`` changed, if one
did. Errors in the model file or its overrides are
:class:`chs_ocp.config.model_file.ModelFileError` naming the model file (``"<model file>
(override)"`` for overrides).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pydantic

from chs_ocp.config.declare import PlausibilityWarning, RuleError, problem_of, unusual_values
from chs_ocp.config.errors import InputFileError, read_toml
from chs_ocp.mine.feasibility import FeasibilityOptions
from chs_ocp.mine.layout import MineLayout
from chs_ocp.mine.path import Path as MinePath
from chs_ocp.mpc.table import MpcTable
from chs_ocp.ocp.options import OcpOptions
from chs_ocp.physics.model import Model, load_model
from chs_ocp.runs.scenario_tables import (
    ControlKnot,
    InitialSpec,
    LinearizeSpec,
    RunKind,
    ScenarioFile,
    SimulateSpec,
    build_path,
)
from chs_ocp.runs.sweep_table import SweepTable
from chs_ocp.sim.simulate import time_grid

__all__ = ["RunKind", "Scenario", "ScenarioError", "load_scenario"]

MODEL_PREFIX = "model."
"""Prefix of ``--set`` keys that are model overrides."""


class ScenarioError(InputFileError):
    """A scenario file (or a ``--set`` override of it) is invalid.

    The source is the scenario file, ``"<file> (--set)"`` for a value set by an override; the
    key is dotted (``""`` for whole-file problems such as bad TOML); see
    :class:`chs_ocp.config.errors.InputFileError`.
    """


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
        The ``[mine]`` table (:data:`chs_ocp.mine.layout.MineTable`).
    path : chs_ocp.mine.path.Path or None
        The ``[path]``: from an entry into a crosscut of ``mine``
        (``chs_ocp.mine.layout.path_entry_to_crosscut``) or from a start pose and segments.
    path_table : dict or None
        The validated ``[path]`` table as written (for :meth:`to_dict`).
    linearize : LinearizeSpec or None
        Options of ``run = "linearize"``.
    feasibility : FeasibilityOptions or None
        The turn of ``run = "feasibility"`` (:mod:`chs_ocp.mine.feasibility`).
    ocp : chs_ocp.ocp.options.OcpOptions or None
        The ``[ocp]`` table (read by ``chs_ocp.runs.ocp``).
    mpc : chs_ocp.mpc.table.MpcTable or None
        The ``[mpc]`` table (read by ``chs_ocp.runs.mpc``).
    sweep : chs_ocp.runs.sweep_table.SweepTable or None
        The ``[sweep]`` table (read by ``chs-ocp sweep``; a single run ignores it).
    file_model_overrides : dict of str to object
        The ``[model_overrides]`` of the file alone, without the ``model.`` ``--set`` keys:
        the NMPC's own (nominal) model, while the plant takes :attr:`model_overrides`.
    set_tables : tuple of str
        Dotted keys of the tables that the ``--set`` overrides created (errors inside them
        are the ``--set``'s).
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
    ocp: OcpOptions | None = None
    mpc: MpcTable | None = None
    feasibility: FeasibilityOptions | None = None
    sweep: SweepTable | None = None
    file_model_overrides: dict[str, object] = field(default_factory=dict)
    set_tables: tuple[str, ...] = ()

    def error(self, key: str, detail: str) -> ScenarioError:
        """A :class:`ScenarioError` naming this scenario's file (or ``--set``) and ``key``."""
        return _error(str(self.source), [*self.sets, *self.set_tables], key, detail)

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
        linearize = _dump(self.linearize)
        if linearize is not None and math.isinf(self.linearize.radius):  # type: ignore[union-attr]
            linearize["radius"] = "inf"
        return {
            "name": self.name,
            "description": self.description,
            "model": str(self.model_file),
            "run": self.run.value,
            "model_overrides": dict(self.model_overrides),
            "initial": _dump(self.initial),
            "simulate": _dump(self.simulate),
            "controls": [_dump(k) for k in self.controls],
            "source": str(self.source),
            "sets": dict(self.sets),
            "mine": None if self.mine is None else self.mine.to_dict(),
            "path": None if self.path_table is None else dict(self.path_table),
            "linearize": linearize,
            "ocp": _dump(self.ocp),
            "mpc": _dump(self.mpc),
            "feasibility": _dump(self.feasibility),
        }


def _dump(obj: Any) -> Any:
    """A validated table as JSON-able file values (None stays None)."""
    return None if obj is None else pydantic.TypeAdapter(type(obj)).dump_python(obj, mode="json")


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------


def _related(key: str, set_key: str) -> bool:
    """``key`` is ``set_key``, lies inside it or contains it."""
    return (key == set_key or key.startswith((f"{set_key}.", f"{set_key}["))
            or set_key.startswith((f"{key}.", f"{key}[")))


def _error(source: str, set_keys: Sequence[str], keys: str | Sequence[str],
           detail: str) -> ScenarioError:
    """A :class:`ScenarioError` for ``keys`` (one key, or the keys a rule involves).

    The key named is the first of ``keys`` related to a key of ``set_keys`` (the set keys
    and the tables they created), else the first; the source is ``"<file> (--set)"`` if the
    key named is, lies inside or contains a key of ``set_keys``.
    """
    keys = (keys,) if isinstance(keys, str) else tuple(keys)
    key = next((k for k in keys if any(_related(k, s) for s in set_keys)), keys[0])
    from_set = any(_related(key, s) for s in set_keys)
    return ScenarioError(f"{source} (--set)" if from_set else source, key, detail)


def _apply_set(data: dict[str, Any], key: str, value: object, error: Any) -> list[str]:
    """Set the dotted ``key`` of the raw scenario ``data`` to ``value``.

    Returns
    -------
    list of str
        Dotted keys of the tables created on the way (absent from ``data`` before).
    """
    parts = key.split(".")
    if not all(parts):
        raise error(key, "is not a valid dotted key")
    known = tuple(ScenarioFile.model_fields)
    if parts[0] not in known:
        raise error(key, f"unknown key; known keys: {', '.join(known)} (or model.<model key>)")
    node, created = data, []
    for depth, part in enumerate(parts[:-1]):
        name = ".".join(parts[: depth + 1])
        if part not in node:
            node[part] = {}
            created.append(name)
        child = node[part]
        if isinstance(child, list):
            raise error(name, "is an array: --set can only replace it as a whole")
        if not isinstance(child, dict):
            raise error(name, "is not a table")
        node = child
    node[parts[-1]] = value
    return created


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

    Warns
    -----
    chs_ocp.config.declare.PlausibilityWarning
        For a value outside its usual range, naming the file and the key.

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

    set_keys = list(scenario_sets)

    def error(keys: str | Sequence[str], detail: str) -> ScenarioError:
        return _error(source, set_keys, keys, detail)

    created = [t for key, value in scenario_sets.items()
               for t in _apply_set(data, key, value, error)]
    set_keys.extend(created)
    try:
        table = ScenarioFile.model_validate(data)
    except pydantic.ValidationError as exc:
        problem = problem_of(exc, ScenarioFile)
        raise error(problem.keys, problem.detail) from None
    for key, detail in unusual_values(table):
        warnings.warn(f"{error(key, detail)}", PlausibilityWarning, stacklevel=2)
    model_file = Path(os.path.normpath(file.parent / table.model))
    if not model_file.is_file():
        raise error("model", f"model file not found: {model_file}")
    file_overrides = table.model_overrides
    try:
        path_ = None if table.path is None else build_path(table.path, table.mine)
    except RuleError as exc:
        raise error(exc.fields, exc.detail) from exc
    return Scenario(
        name=table.name,
        description=table.description,
        model_file=model_file,
        run=table.run,
        model_overrides={**file_overrides, **table.plant_overrides, **model_sets},
        initial=table.initial,
        simulate=table.simulate,
        controls=tuple(table.controls or ()),
        source=file,
        sets=sets,
        mine=table.mine,
        path=path_,
        path_table=None if table.path is None else table.path.model_dump(mode="json"),
        linearize=table.linearize,
        ocp=table.ocp,
        mpc=table.mpc,
        feasibility=table.feasibility,
        sweep=table.sweep,
        file_model_overrides=file_overrides,
        set_tables=tuple(created),
    )

