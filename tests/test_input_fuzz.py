"""Mutated model and scenario files: a valid load or the project's input error, nothing else.

Property-based (hypothesis, derandomized so that the run is reproducible): every shipped model
file, terrain preset and scenario file is mutated at a random key (a value replaced by an
implausible number, a wrong type, an empty table; a key deleted or added) or in its bytes (not
UTF-8, cut short), then loaded (a mutant preset through a copy of ``models/chs_3mbc.toml``
that names it). The load must either succeed or raise the file's :class:`InputFileError` with
a one-line message naming the mutant file (a scenario's model overrides: the model file,
``"<model file> (override)"``); any other exception, or a hang (pytest-timeout), fails.
What loads must also work: the model's dynamics (eqs. 4.24-4.41) are finite at the
initial state of the model, or of the scenario (placed as the run places it; a placement
that does not fit the model is the scenario's input error too).
"""

from __future__ import annotations

import copy
import math
import os
import shutil
import tomllib
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from chs_ocp.config.errors import InputFileError
from chs_ocp.physics.model import Model, load_model
from chs_ocp.runs.common import initial_state
from chs_ocp.runs.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
MODELS = sorted((ROOT / "models").glob("*.toml"))
PRESETS = sorted((ROOT / "models" / "terrain").glob("*.toml"))
HOST = ROOT / "models" / "chs_3mbc.toml"
"""The model file that a mutant preset is loaded through (it names a preset)."""
HOST_PRESET = 'terrain = "terrain/coal_dust.toml"'
SCENARIOS = sorted((ROOT / "problems").glob("*.toml"))

BAD_VALUES = [1e300, -1e300, 1e-300, -1e-300, 0, -1, 0.5, 1000000, 10**12, math.inf,
              -math.inf, math.nan, True, False, "", "x", "1.0", [], [1.0], [1.0] * 50, {},
              {"a": 1}]
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path of a parsed TOML document (tables, arrays of tables, leaves)."""
    found = []
    if isinstance(data, dict):
        for key, value in data.items():
            found.append((*prefix, key))
            found.extend(_paths(value, (*prefix, key)))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            if isinstance(value, dict | list):
                found.extend(_paths(value, (*prefix, i)))
    return found


def _parent(data: Any, path: tuple) -> Any:
    for part in path[:-1]:
        data = data[part]
    return data


@st.composite
def mutated(draw, files: list[Path]) -> tuple[Path, bytes]:
    """A shipped file and the bytes of one mutation of it."""
    file = draw(st.sampled_from(files))
    text = file.read_text()
    kind = draw(st.sampled_from(["value", "value", "value", "delete", "add", "bytes"]))
    if kind == "bytes":
        damage = draw(st.sampled_from(["latin-1", "utf-16", "cut", "binary"]))
        raw = {"latin-1": ("# \u00e9\n" + text).encode("latin-1", "replace"),
               "utf-16": text.encode("utf-16"),
               "cut": text.encode()[: draw(st.integers(1, len(text) - 1))],
               "binary": bytes(draw(st.lists(st.integers(0, 255), min_size=1, max_size=64)))}
        return file, raw[damage]
    data = tomllib.loads(text)
    path = draw(st.sampled_from(_paths(data)))
    parent = _parent(data, path)
    if kind == "value":
        parent[path[-1]] = copy.deepcopy(draw(st.sampled_from(BAD_VALUES)))
    elif kind == "delete":
        del parent[path[-1]]
    else:
        target = parent[path[-1]] if isinstance(parent[path[-1]], dict) else parent
        if isinstance(target, dict):
            target[draw(st.sampled_from(["colour", "mass2", "t_fnal"]))] = 1.0
    return file, tomli_w.dumps(data).encode()


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    """A copy of models/ and problems/, where the mutants are written (relative paths of
    model files and presets resolve as in the repository)."""
    root = tmp_path_factory.mktemp("fuzz")
    for folder in ("models", "problems"):
        shutil.copytree(ROOT / folder, root / folder)
    return root


def _finite_dynamics(model: Model, x0: np.ndarray) -> None:
    u0 = np.repeat(x0[3 : 6 * model.n_mbc : 6], 2)  # track speeds = body speeds
    xdot = np.asarray(model.dynamics()(x0, u0), dtype=float)
    assert np.all(np.isfinite(xdot)), (model.params, xdot)


def _model_works(path: Path) -> None:
    model = load_model(path)
    _finite_dynamics(model, model.initial_state())


def _scenario_works(path: Path) -> None:
    scenario = load_scenario(path)
    model = scenario.load_model()
    _finite_dynamics(model, initial_state(scenario, model))


def _preset_works(path: Path) -> None:
    host = path.parent.parent / f"host-{path.name}"
    assert HOST_PRESET in HOST.read_text()
    host.write_text(HOST.read_text().replace(HOST_PRESET, f'terrain = "terrain/{path.name}"'))
    _model_works(host)


def _overridden_models(raw: bytes, tree: Path) -> list[str]:
    """``"<model file> (override)"`` of the model a mutant scenario names (if it parses)."""
    try:
        model = tomllib.loads(raw.decode())["model"]
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError):
        return []
    if not isinstance(model, str):
        return []
    return [f"{os.path.normpath(tree / 'problems' / model)} (override)"]


def _check(use, file: Path, raw: bytes, tree: Path) -> None:
    target = tree / file.relative_to(ROOT).parent / f"mutant-{file.name}"
    target.write_bytes(raw)
    named = [f"{target}:", f"{target} (--set):"]
    if use is _scenario_works:
        named += _overridden_models(raw, tree)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            use(target)
    except InputFileError as exc:
        message = str(exc)
        assert "\n" not in message, message
        assert any(message.startswith(name) for name in named), (message, named)


@SETTINGS
@given(case=mutated(MODELS))
def test_mutated_model_files_load_or_give_an_input_error(case, tree) -> None:
    _check(_model_works, *case, tree)


@SETTINGS
@given(case=mutated(PRESETS))
def test_mutated_terrain_presets_load_or_give_an_input_error(case, tree) -> None:
    _check(_preset_works, *case, tree)


@SETTINGS
@given(case=mutated(SCENARIOS))
def test_mutated_scenario_files_load_or_give_an_input_error(case, tree) -> None:
    _check(_scenario_works, *case, tree)


@pytest.mark.parametrize("file", MODELS + SCENARIOS, ids=lambda p: p.name)
def test_shipped_files_work_unmutated(file: Path) -> None:
    (_model_works if file.parent.name == "models" else _scenario_works)(file)
