"""Run kind ``linearize``: trim and linearize a scenario's model, write the linear models."""

from __future__ import annotations

import os

from chs_ocp.control.linearize import run_linearize
from chs_ocp.physics.model import Model
from chs_ocp.runs.common import mine_metadata, model_options
from chs_ocp.runs.scenario import Scenario
from chs_ocp.sim.results import Result


def run_linearization(scenario: Scenario, out_dir: str | os.PathLike,
                      model: Model | None = None) -> Result:
    """Trim and linearize the scenario's model (``chs_ocp.control.linearize.run_linearize``).

    Writes the linear models (``linear_*.mat/json``), ``key_bode.png``, ``key_step.png``,
    ``result.npz`` and ``summary.json`` (with the scenario, the model options and, with a
    ``[mine]``, its geometry) into ``out_dir``.

    Raises
    ------
    ScenarioError
        Without a ``[linearize]`` table.
    """
    spec = scenario.linearize
    if spec is None:
        raise scenario.error("linearize", "missing table")
    model = scenario.load_model() if model is None else model
    result = run_linearize(model, spec.speed, spec.radius, out_dir, dt=spec.dt)
    result.metadata["scenario"] = scenario.to_dict()
    result.metadata.setdefault("model_options", model_options(model))
    result.metadata.setdefault("model_name", model.params.name)
    result.metadata.setdefault("model_file", str(model.params.source))
    if scenario.mine is not None:
        result.metadata["mine"] = mine_metadata(scenario.mine)
    result.save(out_dir)
    return result
