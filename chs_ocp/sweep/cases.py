"""The cases of a sweep made into runs: validated, keyed by their effective inputs, placed.

:func:`prepare_cases` loads the scenario once per case, with the case's values as ``--set``
overrides (and its seed as ``mpc.noise.seed``), checks everything a run would check before it
starts (unknown keys, bad values, model keys, option tables), and turns the case into a
:class:`CaseTask`: the text of its effective ``scenario.toml`` and ``model.toml``
(:mod:`chs_ocp.runs.inputs`), which the worker writes into the case directory and runs, and
its key, a hash of those inputs (without the scenario's name and description), the bytes of
the model file and of a tracked plan, and the versions of chs-ocp and CasADi. The key names
the directory (``cases/<key>/``), so a sweep run again finds the cases it finished
(:mod:`chs_ocp.sweep.engine`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import tomli_w

from chs_ocp.config.errors import InputFileError, read_toml
from chs_ocp.config.model_file import SchemaNotice, load_params
from chs_ocp.runs.dispatch import validate_tables
from chs_ocp.runs.inputs import MODEL_FILE, effective_inputs
from chs_ocp.runs.scenario import Scenario, load_scenario
from chs_ocp.runs.scenario_tables import ScenarioFile
from chs_ocp.runs.sweep_table import Case, SweepError, SweepSpec
from chs_ocp.sim.results import software_versions

__all__ = ["CASES_DIR", "CaseTask", "SweepError", "case_label", "package_version",
           "prepare_cases", "toml_literal"]

CASES_DIR = "cases"
"""Sub-directory of a sweep's output that holds one directory per case."""

SEED_KEY = "mpc.noise.seed"
"""The scenario key that receives a case's seed (NMPC runs; measurement noise)."""


def package_version() -> str:
    """The installed chs-ocp version (part of every case's key)."""
    return software_versions().get("chs_ocp", "0+unknown")


def toml_literal(value: Any) -> str:
    """``value`` as the TOML literal that ``--set`` reads back to the same value."""
    return tomli_w.dumps({"v": value}).partition("=")[2].strip()


def case_label(values: Mapping[str, Any]) -> str:
    """``mu_y=0.4, prediction=kinematic``: the last part of every key and its value."""
    def short(v: Any) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    return ", ".join(f"{k.rsplit('.', 1)[-1]}={short(v)}" for k, v in values.items())


@dataclasses.dataclass(frozen=True)
class CaseTask:
    """A case ready to run on any worker: its inputs as text, its directory, its key.

    Attributes
    ----------
    case : Case
        Index, swept values, draw and seed.
    key : str
        16 hex digits of the SHA-256 of the effective inputs (module docstring).
    directory : str
        Absolute path of the case's result directory (``<out>/cases/<key>``).
    scenario_toml, model_toml : str
        Text of the case's ``scenario.toml`` and ``model.toml``.
    timeout : float or None
        Seconds after which the worker stops the run.
    sweep : str
        Id of the sweep running it (not an input: a stop of this sweep stops it, another
        sweep on the same workers is left alone).
    """

    case: Case
    key: str
    directory: str
    scenario_toml: str
    model_toml: str
    timeout: float | None = None
    sweep: str = ""

    @property
    def label(self) -> str:
        """The swept values in short (:func:`case_label`)."""
        return case_label(self.case.values)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _plan_digest(scenario_table: Mapping[str, Any]) -> str | None:
    """SHA-256 of a tracked plan's result file (its contents are inputs of the run too)."""
    plan = (scenario_table.get("mpc") or {}).get("plan")
    if plan is None:
        return None
    result = Path(plan) / "result.npz"
    return _digest(result) if result.is_file() else None


def _check_keys(path: str | os.PathLike, swept: Sequence[str]) -> None:
    """Every swept scenario key lies in a table the scenario has: ``ocp.intervals`` of a
    scenario without ``[ocp]`` is a mistake, not a new table (tables whose keys all have
    defaults, such as ``[initial]`` or ``[mpc.weights]``, may be absent)."""
    data = read_toml(path, SweepError)
    for key in swept:
        top = key.split(".")[0]
        if top == "sweep":
            raise SweepError(os.fspath(path), key, "a sweep cannot vary its own [sweep]")
        field = ScenarioFile.model_fields.get(top)
        if top not in data and "." in key and field is not None and field.default is None:
            raise SweepError(os.fspath(path), key, f"the scenario has no [{top}] table: a "
                                                   "sweep varies what the scenario has")


def _check_case(scenario: Scenario) -> None:
    """What a run would refuse, found before the sweep starts."""
    load_params(scenario.model_file, overrides=scenario.model_overrides)
    validate_tables(scenario)


def prepare_cases(path: str | os.PathLike, spec: SweepSpec, out_dir: str | os.PathLike,
                  sets: Mapping[str, object] | None = None,
                  note: Any = None) -> list[CaseTask]:
    """Validate every case of ``spec`` on the scenario ``path`` and make its task.

    Parameters
    ----------
    path : str or os.PathLike
        The scenario file.
    spec : SweepSpec
        What varies.
    out_dir : str or os.PathLike
        The sweep's output directory (cases go to ``<out_dir>/cases/<key>``).
    sets : mapping, optional
        ``--set`` overrides common to every case (below the swept values).
    note : callable, optional
        ``note(text)`` gets each distinct plausibility warning once.

    Returns
    -------
    list of CaseTask
        In case order.

    Raises
    ------
    SweepError
        Naming the sweep key: a key the scenario does not have, a sweep of ``[sweep]``.
    InputFileError
        A case's value that the scenario or the model file refuses, prefixed with the case.
    """
    base = dict(sets or {})
    out = Path(out_dir).resolve()
    swept = spec.keys
    version = package_version()
    tasks, seen_warnings = [], set()
    _check_keys(path, swept)
    for case in spec.cases():
        values = {**base, **case.values}
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                scenario = load_scenario(path, values)
                if scenario.mpc is not None and SEED_KEY not in values:
                    values[SEED_KEY] = case.seed
                    scenario = load_scenario(path, values)
                _check_case(scenario)
                scenario_table, model_table = effective_inputs(scenario)
        except SweepError:
            raise
        except InputFileError as exc:
            raise type(exc)(exc.source, exc.key, f"{exc.detail} (sweep case {case.index}: "
                                                 f"{case_label(case.values)})") from None
        for warning in caught:
            text = str(warning.message)
            if not issubclass(warning.category, SchemaNotice) and text not in seen_warnings:
                seen_warnings.add(text)
                if note is not None:
                    note(f"{warning.category.__name__}: {text}")
        key = _case_key(scenario, scenario_table, model_table, version)
        tasks.append(CaseTask(
            case=case, key=key, directory=str(out / CASES_DIR / key),
            scenario_toml=_inputs_text(scenario, case, scenario_table),
            model_toml=(f"# The model of sweep case {case.index} of {scenario.source}\n"
                        + tomli_w.dumps(model_table)),
            timeout=spec.timeout))
    return tasks


_NOT_KEYED = ("name", "description")
"""Scenario keys that do not change a run (a new description does not run a sweep again)."""


def _case_key(scenario: Scenario, scenario_table: Mapping[str, Any],
              model_table: Mapping[str, Any], version: str) -> str:
    import casadi

    inputs = {k: v for k, v in scenario_table.items() if k not in _NOT_KEYED}
    blob = json.dumps({"scenario": inputs, "model": model_table,
                       "model_file": _digest(scenario.model_file),
                       "plan": _plan_digest(scenario_table), "version": version,
                       "casadi": casadi.__version__}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _inputs_text(scenario: Scenario, case: Case, table: Mapping[str, Any]) -> str:
    sets = " ".join(f"--set {k}={toml_literal(v)}" for k, v in scenario.sets.items())
    header = (f"# Sweep case {case.index} of {scenario.source}: {sets}\n"
              f"# `chs-ocp run` this file to repeat the case (its model: {MODEL_FILE}).\n")
    return header + tomli_w.dumps(dict(table))

