"""Running scenarios: open-loop simulation, metrics of a run, and writing its files.

:func:`run_simulation` simulates a :class:`chs_ocp.scenario.Scenario` under its track-speed
schedule and attaches the metrics of :func:`simulation_metrics`. :func:`write_outputs` writes
what every run leaves in its directory: ``result.npz`` and ``summary.json`` first (atomically),
then the PNG figures and ``animation.gif``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Polygon

from chs_ocp.clearance import clearance_names, exact_clearances
from chs_ocp.mine import MineLayout
from chs_ocp.model import Model
from chs_ocp.path import Path as MinePath
from chs_ocp.plots import plot_result
from chs_ocp.results import Result
from chs_ocp.scenario import RunKind, Scenario
from chs_ocp.simulate import simulate
from chs_ocp.topview import ANIMATION_FILE, BACKGROUND_COLOUR, Background, animate_result

__all__ = [
    "add_mine_and_path",
    "background",
    "clearance_metrics",
    "initial_state",
    "mine_metadata",
    "path_metrics",
    "run_linearization",
    "run_optimization",
    "run_scenario",
    "run_simulation",
    "simulation_metrics",
    "write_outputs",
]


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
        ``progress(step, t, t_final)``, passed to ``chs_ocp.simulate.simulate``.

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


def initial_state(scenario: Scenario, model: Model) -> np.ndarray:
    """The scenario's initial state (6N,): laid along its path (``s_head``) or straight.

    Raises
    ------
    ScenarioError
        Naming ``initial.s_head`` or ``initial.e_d`` if the placement does not fit the model.
    """
    key = "initial.s_head" if scenario.initial.s_head is not None else "initial.e_d"
    try:
        return scenario.initial.state(model, scenario.path)
    except ValueError as exc:
        raise scenario.error(key, str(exc)) from exc


def add_mine_and_path(result: Result, model: Model, scenario: Scenario) -> Result:
    """Attach the mine geometry and the clearance and path-tracking metrics to a train run.

    With a ``[mine]``: ``metadata["mine"]`` = ``{"layout": [mine] table, "pillars": [vertex
    lists [m]], "barriers": [...]}`` and the metric ``min_clearance_m`` (exact signed
    clearance of every MBC footprint and pig to every obstacle, minimum over bodies and time;
    negative: penetrating). With a ``[path]``: the metrics ``max_lateral_offset_m`` and
    ``rms_lateral_offset_m`` per MBC (lists in MBC order) of the MBC centres from the path.

    Parameters
    ----------
    result : Result
        With the train's states (any kind of run: simulation, OCP, MPC).
    model : Model
        The model (geometry, tail rail).
    scenario : Scenario
        Its mine and path.

    Returns
    -------
    Result
        ``result``, updated in place.
    """
    if scenario.mine is not None:
        result.metadata["mine"] = mine_metadata(scenario.mine)
        result.metrics.update(clearance_metrics(result, model, scenario.mine))
    if scenario.path is not None:
        result.metrics.update(path_metrics(result, model, scenario.path))
    return result


def mine_metadata(layout: MineLayout) -> dict[str, Any]:
    """``{"layout": ..., "pillars": [[[x, y], ...], ...], "barriers": [...]}`` [m]."""
    return {"layout": layout.to_dict(),
            "pillars": [p.tolist() for p in layout.pillars()],
            "barriers": [b.tolist() for b in layout.barriers()]}


def clearance_metrics(result: Result, model: Model, layout: MineLayout) -> dict[str, Any]:
    """``min_clearance_m``: exact signed clearance (``chs_ocp.clearance.exact_clearances``),
    minimum over every MBC footprint, pig and obstacle and over the run [m], and
    ``min_clearance_per_body_m`` (``clearance_mbc_1..N, clearance_pig_1..n_pig``)."""
    values = exact_clearances(model, layout, result.x)
    names = clearance_names(model)
    return {"min_clearance_m": float(np.min(values["min_clearance"])),
            "min_clearance_per_body_m": {name: float(np.min(values[name])) for name in names}}


def path_metrics(result: Result, model: Model, path: MinePath) -> dict[str, Any]:
    """Lateral offsets of the MBC centres from the path: ``max_lateral_offset_m`` (of
    ``|offset|``) and ``rms_lateral_offset_m``, lists in MBC order [m].

    Each MBC is projected on the path sample by sample (``Path.project``), the previous
    progress as ``s_guess``, so that it stays on its own branch where the path passes close to
    itself.
    """
    worst, rms = [], []
    for i in range(1, model.n_mbc + 1):
        x, y = result.state(f"X_{i}"), result.state(f"Y_{i}")
        s_guess = None
        lateral = np.empty(x.size)
        for k in range(x.size):
            proj = path.project(x[k], y[k], s_guess=s_guess)
            s_guess, lateral[k] = float(proj.s), float(proj.lateral)
        worst.append(float(np.max(np.abs(lateral))))
        rms.append(float(np.sqrt(np.mean(lateral**2))))
    return {"max_lateral_offset_m": worst, "rms_lateral_offset_m": rms}


def background(scenario: Scenario) -> Background | None:
    """The mine under the top view: the obstacle polygons and the path's centreline."""
    if scenario.mine is None and scenario.path is None:
        return None
    polygons = [] if scenario.mine is None else scenario.mine.obstacles()
    path = scenario.path

    def draw(ax: Axes) -> None:
        for vertices in polygons:
            ax.add_patch(Polygon(vertices, closed=True, facecolor=BACKGROUND_COLOUR,
                                 edgecolor="0.5", zorder=1))
        if path is not None:
            x, y, _, _ = path.point(np.linspace(0.0, path.length, 400))
            ax.plot(x, y, color="0.35", linestyle=(0, (6, 4)), linewidth=0.8, zorder=1.5,
                    label="path")

    return draw


def simulation_metrics(result: Result, model: Model) -> dict[str, Any]:
    """Scalar figures of merit of a train trajectory.

    Parameters
    ----------
    result : Result
        With states ``X_i, Y_i, theta_i`` and outputs ``slip_R_i, slip_L_i``, ``e_D_k`` for
        every dolly and ``dolly_residual``.
    model : Model
        The model that produced it (dolly travel limits, tail).

    Returns
    -------
    dict
        ``t_end_s``; per MBC (lists in MBC order) ``final_X_m``, ``final_Y_m``,
        ``final_theta_deg`` and ``max_abs_slip`` [-] (both tracks); with pigs (N >= 2 or a
        tail) per dolly k = 2..n_pig + 1 (the tail dolly N + 1 last) ``max_dolly_excursion_m``
        (max ``|e_D(t) - e_D(0)|``) and the scalar ``min_dolly_margin_m``: the smallest
        distance of any dolly to a travel limit over the run (negative: beyond it); and
        ``max_dolly_residual_N``, the largest change of a dolly normal force in the last
        Newton step of the smoothed ``|N|`` problem (``dolly_residual``; 0 when converged).
    """
    params = model.params
    mbcs = range(1, params.n_mbc + 1)
    out = result.outputs
    metrics: dict[str, Any] = {
        "t_end_s": float(result.t[-1]),
        "final_X_m": [float(result.state(f"X_{i}")[-1]) for i in mbcs],
        "final_Y_m": [float(result.state(f"Y_{i}")[-1]) for i in mbcs],
        "final_theta_deg": [math.degrees(result.state(f"theta_{i}")[-1]) for i in mbcs],
        "max_abs_slip": [
            float(np.max(np.abs(np.concatenate((out[f"slip_R_{i}"], out[f"slip_L_{i}"])))))
            for i in mbcs
        ],
    }
    if params.n_pig:
        dolly = params.dolly
        e_d = np.column_stack([out[f"e_D_{k}"] for k in range(2, params.n_pig + 2)])
        metrics["max_dolly_excursion_m"] = np.max(np.abs(e_d - e_d[0]), axis=0).tolist()
        metrics["min_dolly_margin_m"] = float(
            np.min(np.minimum(e_d - dolly.travel_min, dolly.travel_max - e_d))
        )
    if "dolly_residual" in out:
        metrics["max_dolly_residual_N"] = float(np.max(np.abs(out["dolly_residual"])))
    return metrics


def write_outputs(result: Result, model: Model, out_dir: str | os.PathLike,
                  background: Background | None = None,
                  note: Callable[[str], None] | None = None) -> Path:
    """Write a train run into ``out_dir``: result files, figures, animation.

    Parameters
    ----------
    result : Result
        A simulation (or any result with the train's states, inputs and outputs).
    model : Model
        The model that produced it.
    out_dir : str or os.PathLike
        Directory (created if needed).
    background : list of polygons or callable, optional
        Mine layout under the top view and the animation (:mod:`chs_ocp.topview`).
    note : callable, optional
        ``note(text)`` is told what is being written (progress display).

    Returns
    -------
    Path
        ``out_dir``.
    """
    out = Path(out_dir)
    result.save(out)
    if note is not None:
        note("writing figures")
    plot_result(result, model, out, background=background)
    if note is not None:
        note("writing animation")
    animate_result(result, model, out / ANIMATION_FILE, background=background)
    return out


def run_linearization(scenario: Scenario, out_dir: str | os.PathLike,
                      model: Model | None = None) -> Result:
    """Trim and linearize the scenario's model (``chs_ocp.linearize.run_linearize``).

    Writes the linear models (``linear_*.mat/json``), ``key_bode.png``, ``key_step.png``,
    ``result.npz`` and ``summary.json`` (with the scenario, the model options and, with a
    ``[mine]``, its geometry) into ``out_dir``.

    Raises
    ------
    ScenarioError
        Without a ``[linearize]`` table.
    """
    from chs_ocp.linearize import run_linearize  # python-control: only when linearizing

    spec = scenario.linearize
    if spec is None:
        raise scenario.error("linearize", "missing table")
    model = scenario.load_model() if model is None else model
    result = run_linearize(model, spec.speed, spec.radius, out_dir, dt=spec.dt)
    result.metadata["scenario"] = scenario.to_dict()
    result.metadata.setdefault("model_options", _options(model))
    result.metadata.setdefault("model_name", model.params.name)
    result.metadata.setdefault("model_file", str(model.params.source))
    if scenario.mine is not None:
        result.metadata["mine"] = mine_metadata(scenario.mine)
    result.save(out_dir)
    return result


def run_optimization(scenario: Scenario, out_dir: str | os.PathLike,
                     progress: Callable[..., None] | None = None) -> Result:
    """Solve the scenario's trajectory optimization (``chs_ocp.ocp_scenario.run_ocp``)."""
    from chs_ocp.ocp_scenario import run_ocp  # ocp_scenario imports this module's neighbours

    return run_ocp(scenario, out_dir, progress=progress)


def run_closed_loop_mpc(scenario: Scenario, out_dir: str | os.PathLike,
                        progress: Callable[..., None] | None = None) -> Result:
    """Run the scenario's closed-loop NMPC (``chs_ocp.mpc_scenario.run_mpc``)."""
    from chs_ocp.mpc_scenario import run_mpc  # mpc_scenario imports this module

    return run_mpc(scenario, out_dir, progress=progress)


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
    if kind is RunKind.LINEARIZE:
        return run_linearization(scenario, out_dir, model)
    if kind in (RunKind.OCP, RunKind.MPC):
        result = (run_optimization if kind is RunKind.OCP else run_closed_loop_mpc)(
            scenario, out_dir, progress)
        model = scenario.load_model() if model is None else model
        result.metadata.setdefault("scenario", scenario.to_dict())
        result.metadata.setdefault("model_options", _options(model))
        add_mine_and_path(result, model, scenario)
    else:
        model = scenario.load_model() if model is None else model
        result = run_simulation(scenario, model, progress)
    write_outputs(result, model, out_dir, background=background(scenario), note=note)
    return result


def _options(model: Model) -> dict[str, Any]:
    """The model options as JSON-able data (as ``simulate`` stores them)."""
    return {k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(model.options).items()}
