"""Trajectory optimization from a scenario file: ``run_ocp`` of its ``[ocp]`` table.

The ``[ocp]`` table (its keys, defaults and ranges) is declared by
:class:`chs_ocp.ocp.options.OcpOptions` and validated when the scenario is loaded
(:attr:`chs_ocp.runs.scenario.Scenario.ocp`); this module checks what the table needs of the
rest of the scenario and runs the optimization.

The turn and tracking problems need a ``[path]`` (and the turn a ``[mine]``); the train starts
as ``[initial]`` places it. The problem and its warm start are built by
:mod:`chs_ocp.runs.ocp_problem`.

``optimizer_overrides`` let the optimizer work on a smoother model than the scenario's (e.g. a
larger dolly friction smoothing, whose default makes the dollies a stiff damper); the scenario's
model stays the nominal one: with ``resimulate`` the optimal track speeds are re-simulated on
it (:func:`chs_ocp.ocp.problem.replay`) and the agreement is reported in the metrics
(``resimulation``; ``resimulation_optimizer_model`` too when the two models differ).
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Callable
from pathlib import Path

from chs_ocp.config.declare import fields_of
from chs_ocp.mine.clearance import clearance_names, exact_clearances
from chs_ocp.mine.layout import MineLayout
from chs_ocp.ocp.options import OcpOptions
from chs_ocp.ocp.problem import SolverOptions, replay, solve
from chs_ocp.physics.model import Model
from chs_ocp.runs.ocp_problem import build_problem, ocp_spec, optimizer_model
from chs_ocp.runs.plan import continuation_start, in_layout, plan_by_continuation
from chs_ocp.runs.scenario import Scenario
from chs_ocp.sim.results import Result
from chs_ocp.viz.topview import figure_title, new_figure, save_png


def run_ocp(scenario: Scenario, out_dir: str | os.PathLike | None = None,
            progress: Callable[..., None] | None = None) -> Result:
    """Solve the scenario's trajectory-optimization problem and verify it by re-simulation.

    Parameters
    ----------
    scenario : Scenario
        With ``run = "ocp"`` (or used by ``chs-ocp optimize``) and an ``[ocp]`` table.
    out_dir : str or os.PathLike, optional
        With a ``[mine]``, ``clearances.png`` (exact clearance of every body over time, the
        optimum and its re-simulation) is written there; ``runs.run_scenario`` writes the rest.
    progress : callable, optional
        ``progress(text)`` is told the stages (warm start, solve, re-simulation).

    Returns
    -------
    Result
        Kind ``"ocp"`` (see :func:`chs_ocp.ocp.problem.solve`), with the ``[ocp]`` table in
        ``metadata["ocp"]``; ``success`` False (with the violated constraints in
        ``message``) when the solver fails. With ``resimulate``, ``metrics["resimulation"]``
        (:func:`chs_ocp.ocp.problem.replay` on the scenario's model) and, with
        ``optimizer_overrides``, ``metrics["resimulation_optimizer_model"]``; ``success`` is
        False too when the re-simulation on the scenario's model stops or touches a pillar
        (the clearance is constrained at the grid nodes only: a coarse grid can cut a corner).
    """
    spec = ocp_spec(scenario)
    nominal = scenario.load_model()
    model = optimizer_model(scenario, spec, nominal)
    say = progress or (lambda *args, **kwargs: None)
    if spec.warm_start == "continuation":
        result = _by_continuation(scenario, spec, say)
    else:
        result = _solved(scenario, spec, model, say)
    result.metadata["ocp"] = dataclasses.asdict(spec)
    result.metadata["model_file"] = str(scenario.model_file)
    result.metadata["model_name"] = nominal.params.name  # the summary's "model" row
    result.metadata["scenario"] = scenario.to_dict()
    say(f"ocp: {result.message} (T = {result.metrics['final_time_s']:.2f} s, "
        f"{result.stats['iterations']} iterations, {result.stats['solve_time_s']:.1f} s)")
    if spec.resimulate and result.success:
        replays = {"resimulation": nominal}
        if model is not nominal:
            replays["resimulation_optimizer_model"] = model
        sims = {}
        for key, plant in replays.items():
            say(f"ocp: {key.replace('_', ' ')}")
            sims[key], result.metrics[key] = replay(result, plant, layout=scenario.mine)
            if sims[key].stats.get("stop_reason") == "interrupted":
                raise KeyboardInterrupt  # Ctrl-C during the re-simulation
        check = result.metrics["resimulation"]
        if not check["success"] or check.get("min_clearance_m", 0.0) < 0.0:
            result.success = False  # e.g. a body cuts a pillar corner between two nodes
            reason = check["message"] or (f"clearance to the pillars "
                                          f"{check['min_clearance_m']:.3g} m < 0")
            result.message += f"; the re-simulation fails: {reason}"
        if out_dir is not None and scenario.mine is not None:
            Path(out_dir).mkdir(parents=True, exist_ok=True)
            clearance_figure(result, nominal, scenario.mine, sims["resimulation"],
                             Path(out_dir) / "clearances.png")
    return result


def _solved(scenario: Scenario, spec: OcpOptions, model: Model, say) -> Result:
    """The scenario's problem solved from its warm start (``metadata["warm_start_used"]``)."""
    say(f"ocp: building {spec.problem} (warm start by {spec.warm_start})")
    try:
        problem, guess = build_problem(scenario, model, spec)
    except ValueError as exc:  # e.g. an initial state beyond the track limits
        raise scenario.error(_scenario_key(str(exc)), str(exc)) from exc
    if guess is None and spec.problem != "straight_run":
        say(f"ocp: the {spec.warm_start} warm start is not usable (it stopped or touched a "
            "pillar): a cold start")
    say(f"ocp: solving with {spec.solver}, {spec.transcription}, {spec.intervals} intervals")
    result = solve(problem, spec.transcription_method(),
                   SolverOptions(solver=spec.solver, max_iter=spec.max_iter, tol=spec.tol,
                                 hessian=spec.hessian), guess)
    result.metadata["warm_start_used"] = spec.warm_start if guess is not None else "none"
    return result


def _by_continuation(scenario: Scenario, spec: OcpOptions, say) -> Result:
    """The turn solved by continuation from ``continuation_from_width`` to the scenario's
    layout (:func:`chs_ocp.runs.plan.plan_by_continuation`, the first step warm-started by
    the NMPC): the last step's optimum, with ``metadata["continuation"]`` (every step); not a
    success, naming the step, when a step before the scenario's was not accepted."""
    if scenario.mine is None:
        raise scenario.error("mine", "warm_start = 'continuation' needs a [mine] table")
    start = continuation_start(scenario.mine, spec.continuation_from_width)
    try:
        plan = plan_by_continuation(in_layout(scenario, start), scenario.mine,
                                    steps=spec.continuation_steps, ocp={"warm_start": "nmpc"},
                                    progress=say)
    except ValueError as exc:  # e.g. an initial state beyond the track limits
        raise scenario.error(_scenario_key(str(exc)), str(exc)) from exc
    result = plan.steps[-1].result
    result.metadata["warm_start_used"] = "continuation"
    result.metadata["continuation"] = plan.summary()
    if not plan.accepted:  # a step not accepted (the last, or one before the scenario's layout)
        result.success = False
        result.message = plan.message
    return result


def clearance_figure(result: Result, model: Model, layout: MineLayout,
                     simulation: Result | None, path: Path) -> Path:
    """Exact clearance of every MBC and pig over time (solid), of a re-simulation (dotted).

    Parameters
    ----------
    result : Result
        An OCP solution.
    model : Model
        The train.
    layout : MineLayout
        The mine.
    simulation : Result, optional
        Its re-simulation.
    path : Path
        PNG file, written atomically.

    Returns
    -------
    Path
        ``path``.
    """
    fig = new_figure((7.0, 3.6))
    ax = fig.add_subplot()
    runs = [(result, "-", "")] + ([(simulation, ":", " (re-simulated)")] if simulation else [])
    for run, style, note in runs:
        values = exact_clearances(model, layout, run.x)
        for k, name in enumerate(clearance_names(model)):
            ax.plot(run.t, values[name], style, color=f"C{k}",
                    label=name.removeprefix("clearance_").replace("_", " ") + note)
    margin = result.metadata.get("ocp", {}).get("margin")
    if margin is not None:
        ax.axhline(margin, color="0.4", linestyle="--", linewidth=0.8, label="margin")
    ax.set(xlabel="t [s]", ylabel="clearance to the pillars [m]",
           title=figure_title(result, model.params, "Clearances"))
    ax.set_ylim(min(-0.1, ax.get_ylim()[0]), min(ax.get_ylim()[1], 4.0))
    ax.legend(ncol=2, fontsize=7)
    return save_png(fig, path)


#: Fields of :class:`chs_ocp.ocp.problem.OCP` that are not ``[ocp]`` keys, and the key responsible.
_OCP_FIELD_KEYS = {"u0": "ocp.track_speed_max", "x0": "initial"}


def _scenario_key(message: str) -> str:
    """The scenario key behind an ``OCP.<field>`` or ``MPCOptions.<field>`` error message:
    the field's own ``[ocp]`` key, the key that sets a derived field (the initial track
    speeds ``u0`` against ``track_speed_max``, the initial state), else ``initial``."""
    named = re.search(r"\bOCP\.(\w+)|MPCOptions\.(\w+)", message)
    if named is None:
        return "initial"
    field = next(g for g in named.groups() if g)
    if field in _OCP_FIELD_KEYS:
        return _OCP_FIELD_KEYS[field]
    return f"ocp.{field}" if field in fields_of(OcpOptions) else "ocp"
