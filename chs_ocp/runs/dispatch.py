"""One entry point for every run kind of a scenario file: :func:`run_scenario`.

``RUN_KINDS`` maps a scenario's ``run`` to the function of its run module; each run module
imports only downwards (:mod:`chs_ocp.runs.common` and the layers below), so adding a run
kind is a new module and a row here (see :data:`RUN_KINDS`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from chs_ocp.config.errors import InputFileError
from chs_ocp.physics.model import Model
from chs_ocp.runs.common import (
    add_mine_and_path,
    background,
    model_options,
    previous_result_files,
    remove_stale,
    write_outputs,
)
from chs_ocp.runs.feasibility import run_feasibility
from chs_ocp.runs.inputs import MODEL_FILE, SCENARIO_FILE, write_inputs
from chs_ocp.runs.linearize import run_linearization
from chs_ocp.runs.mpc import mpc_spec, run_mpc
from chs_ocp.runs.ocp import run_ocp
from chs_ocp.runs.ocp_problem import ocp_spec
from chs_ocp.runs.scenario import RunKind, Scenario
from chs_ocp.runs.simulate import run_simulation
from chs_ocp.sim.results import Result, atomic_write_bytes

RUN_KINDS: dict[RunKind, Callable[..., Result]] = {
    RunKind.OCP: run_ocp,
    RunKind.MPC: run_mpc,
}
"""Run kinds whose module runs them as ``run_<kind>(scenario, out_dir, progress=)``; their
results get the train's figures and animation here. ``simulate`` (the train's figures too)
and ``linearize`` (its own linear-model files) are run by :func:`_run_kind` directly."""


def run_scenario(scenario: Scenario, out_dir: str | os.PathLike, kind: RunKind | None = None,
                 model: Model | None = None, progress: Callable[..., None] | None = None,
                 note: Callable[[str], None] | None = None) -> Result:
    """Run a scenario and write every file of the run into ``out_dir``.

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    out_dir : str or os.PathLike
        Output directory (created if needed).
    kind : RunKind, optional
        What to run (default: the scenario's ``run``).
    model : Model, optional
        The scenario's model if already loaded.
    progress : callable, optional
        Progress callback of the run (``progress(step, t, t_final)`` for simulations).
    note : callable, optional
        ``note(text)`` is told what is being written.

    Returns
    -------
    Result
        Simulation and OCP runs: ``result.npz``, ``summary.json`` (metrics, with a mine
        ``min_clearance_m`` and ``metadata.mine.pillars``, with a path the lateral offsets),
        the PNG figures (pillars under the top view) and ``animation.gif``. Linearization: see
        :func:`run_linearization`.

    Raises
    ------
    ScenarioError
        Missing tables for the kind of run, a placement that does not fit the model.
    """
    kind = scenario.run if kind is None else RunKind(kind)
    validate_tables(scenario)
    out = Path(out_dir)
    created = not out.exists()
    previous = previous_result_files(out)
    out.mkdir(parents=True, exist_ok=True)
    older_inputs = {f: f.read_bytes() for f in (out / SCENARIO_FILE, out / MODEL_FILE)
                    if f.is_file()}
    inputs = write_inputs(scenario, out, kind)  # first: an interrupted run keeps them too
    try:
        result = _run_kind(scenario, out, kind, model, progress, note)
    except InputFileError:  # bad input found by the run: leave the directory as it was
        for file in inputs:
            if file in older_inputs:
                atomic_write_bytes(file, older_inputs[file])
            else:
                file.unlink(missing_ok=True)
        if created and not any(out.iterdir()):
            out.rmdir()
        raise
    remove_stale(previous)
    return result


def validate_tables(scenario: Scenario) -> None:
    """Validate every option table the scenario has, whichever kind runs: a bad ``[ocp]`` or
    ``[mpc]`` value (``--set mpc.t_final=-5`` in a simulate run) is bad input, not ignored.

    Raises
    ------
    ScenarioError
        Naming the key.
    """
    if scenario.ocp is not None:
        ocp_spec(scenario)
    if scenario.mpc is not None:
        mpc_spec(scenario)


def _run_kind(scenario: Scenario, out: Path, kind: RunKind, model: Model | None,
              progress: Callable[..., None] | None,
              note: Callable[[str], None] | None) -> Result:
    """Run one kind and write its files (see :func:`run_scenario`)."""
    if kind is RunKind.LINEARIZE:
        return run_linearization(scenario, out, model)
    if kind is RunKind.FEASIBILITY:
        return run_feasibility(scenario, out, model, progress)
    if kind in RUN_KINDS:
        result = RUN_KINDS[kind](scenario, out, progress=progress)
        model = scenario.load_model() if model is None else model
        result.metadata.setdefault("scenario", scenario.to_dict())
        result.metadata.setdefault("model_options", model_options(model))
        add_mine_and_path(result, model, scenario)
    else:
        model = scenario.load_model() if model is None else model
        result = run_simulation(scenario, model, progress)
    write_outputs(result, model, out, background=background(scenario), note=note)
    return result
