"""The effective inputs of a run, written into its result directory as TOML.

Every run directory gets ``scenario.toml`` (the scenario after ``--set``) and ``model.toml``
(the scenario's model file after its ``[model_overrides]``: the model a controller believes),
written before the run starts, so that an interrupted run keeps them too. The plant's own
overrides (``--set model.*`` and ``[plant_overrides]``) stay in ``scenario.toml`` as
``[plant_overrides]``. ``chs-ocp run results/<name>/scenario.toml`` therefore repeats the run:
same scenario, same controller model, same plant.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import tomli_w

from chs_ocp.config.declare import PlausibilityWarning
from chs_ocp.config.model_file import SchemaNotice, load_params
from chs_ocp.runs.scenario import RunKind, Scenario
from chs_ocp.sim.results import atomic_write_bytes

SCENARIO_FILE = "scenario.toml"
MODEL_FILE = "model.toml"

_NOT_INPUTS = ("source", "sets", "model_overrides")
"""Keys of :meth:`Scenario.to_dict` that are provenance, or folded into ``model.toml``."""


def _without_none(value: Any) -> Any:
    """TOML has no null: drop None entries of tables (recursively); keep list entries."""
    if isinstance(value, dict):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_none(v) for v in value]
    return value


def effective_inputs(scenario: Scenario, kind: RunKind | None = None
                     ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The scenario and its model as the tables of ``scenario.toml`` and ``model.toml``.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario (after ``--set``).
    kind : RunKind, optional
        The kind actually run, if not the scenario's ``run`` (``chs-ocp simulate FILE``).

    Returns
    -------
    scenario_table : dict
        The validated scenario (file keys), its ``model`` the sibling ``model.toml``, its
        plant-only overrides as ``[plant_overrides]``; no ``[model_overrides]`` (they are in
        the model file).
    model_table : dict
        The model file after the scenario's ``[model_overrides]``, in the model-file schema.
    """
    data = scenario.to_dict()
    nominal = scenario.file_model_overrides
    plant = {k: v for k, v in scenario.model_overrides.items()
             if k not in nominal or nominal[k] != v}
    table = {k: v for k, v in data.items() if k not in _NOT_INPUTS}
    table["model"] = MODEL_FILE
    if kind is not None:
        table["run"] = RunKind(kind).value
    if plant:
        table["plant_overrides"] = plant
    initial = table["initial"]
    if initial.get("s_head") is not None:  # the path places the train: no x, y, heading, e_d
        table["initial"] = {"s_head": initial["s_head"], "speed": initial["speed"]}
    if not table.get("controls"):
        table.pop("controls", None)
    plan = (table.get("mpc") or {}).get("plan")
    if plan is not None:  # relative to the scenario file: resolved, so that the copy finds it
        table["mpc"] = {**table["mpc"], "plan": os.path.normpath(
            Path(scenario.source).resolve().parent / plan)}
    with warnings.catch_warnings():  # the run's own loading of the model gives the notices
        warnings.simplefilter("ignore", SchemaNotice)
        warnings.simplefilter("ignore", PlausibilityWarning)
        params = load_params(scenario.model_file, overrides=nominal)
    return _without_none(table), params.to_dict()


def write_inputs(scenario: Scenario, out_dir: str | os.PathLike,
                 kind: RunKind | None = None) -> tuple[Path, Path]:
    """Write ``scenario.toml`` and ``model.toml`` into ``out_dir`` (atomically; ``kind`` as
    in :func:`effective_inputs`).

    Returns
    -------
    tuple of Path
        The two files.
    """
    scenario_table, model_table = effective_inputs(scenario, kind)
    out = Path(out_dir)
    sets = " ".join(f"--set {k}={v!r}" for k, v in scenario.sets.items())
    header = (f"# Effective inputs of a chs-ocp run of {scenario.source} {sets}".rstrip() + "\n"
              "# `chs-ocp run` this file to repeat the run.\n")
    files = (
        atomic_write_bytes(out / SCENARIO_FILE,
                           (header + tomli_w.dumps(scenario_table)).encode()),
        atomic_write_bytes(out / MODEL_FILE,
                           (f"# The model of {scenario.source}: {scenario.model_file} after its "
                            "[model_overrides]\n" + tomli_w.dumps(model_table)).encode()),
    )
    return files
