"""Run kind ``simulate``: the scenario's train open loop under its track-speed schedule."""

from __future__ import annotations

from collections.abc import Callable

from chs_ocp.physics.model import Model
from chs_ocp.runs.common import add_mine_and_path, initial_state, simulation_metrics
from chs_ocp.runs.scenario import Scenario
from chs_ocp.sim.results import Result
from chs_ocp.sim.simulate import simulate


def run_simulation(
    scenario: Scenario,
    model: Model | None = None,
    progress: Callable[[int, float, float], None] | None = None,
) -> Result:
    """Simulate a scenario open loop under its track-speed schedule.

    Parameters
    ----------
    scenario : Scenario
        With ``simulate`` and ``controls``.
    model : Model, optional
        The scenario's model if already loaded (default: ``scenario.load_model()``).
    progress : callable, optional
        ``progress(step, t, t_final)``, passed to ``chs_ocp.sim.simulate.simulate``.

    Returns
    -------
    Result
        The simulation, with ``metadata["scenario"]`` (:meth:`Scenario.to_dict`) and
        ``metrics`` from :func:`simulation_metrics`.

    Raises
    ------
    ScenarioError
        If the scenario has no ``[simulate]`` table, or its initial state or schedule does not
        fit the model.
    """
    sim = scenario.simulate
    if sim is None:
        raise scenario.error("simulate", "missing table")
    model = scenario.load_model() if model is None else model
    x0 = initial_state(scenario, model)
    controls = scenario.controls_array(sim.dt, sim.t_final, model.nu)
    result = simulate(model, x0, controls, sim.t_final, dt=sim.dt, method=sim.method,
                      progress=progress)
    result.metadata["scenario"] = scenario.to_dict()
    result.metrics.update(simulation_metrics(result, model))
    add_mine_and_path(result, model, scenario)
    return result
