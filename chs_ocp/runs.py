"""Running scenarios: open-loop simulation, metrics of a run, and writing its files.

:func:`run_simulation` simulates a :class:`chs_ocp.scenario.Scenario` under its track-speed
schedule and attaches the metrics of :func:`simulation_metrics`. :func:`write_outputs` writes
what every run leaves in its directory: ``result.npz`` and ``summary.json`` first (atomically),
then the PNG figures and ``animation.gif``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from chs_ocp.model import Model
from chs_ocp.plots import plot_result
from chs_ocp.results import Result
from chs_ocp.scenario import Scenario
from chs_ocp.simulate import simulate
from chs_ocp.topview import ANIMATION_FILE, Background, animate_result

__all__ = ["run_simulation", "simulation_metrics", "write_outputs"]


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
    try:
        x0 = scenario.initial.state(model)
    except ValueError as exc:
        raise scenario.error("initial.e_d", str(exc)) from exc
    controls = scenario.controls_array(sim.dt, sim.t_final, model.nu)
    result = simulate(model, x0, controls, sim.t_final, dt=sim.dt, method=sim.method,
                      progress=progress)
    result.metadata["scenario"] = scenario.to_dict()
    result.metrics.update(simulation_metrics(result, model))
    return result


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
