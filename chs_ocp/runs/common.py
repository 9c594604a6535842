"""What every run kind shares: the initial state, the metrics of a run, and its files.

:func:`write_outputs` writes what every run leaves in its directory: ``result.npz`` and
``summary.json`` first (atomically), then the PNG figures and ``animation.gif``.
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

from chs_ocp.mine.clearance import clearance_metrics
from chs_ocp.mine.layout import MineLayout
from chs_ocp.mine.path import Path as MinePath
from chs_ocp.physics.model import Model
from chs_ocp.runs.scenario import Scenario
from chs_ocp.sim.results import Result
from chs_ocp.viz.plots import plot_result
from chs_ocp.viz.topview import ANIMATION_FILE, BACKGROUND_COLOUR, Background, animate_result

__all__ = [
    "add_mine_and_path",
    "background",
    "initial_state",
    "mine_metadata",
    "model_options",
    "path_metrics",
    "previous_result_files",
    "remove_stale",
    "simulation_metrics",
    "write_outputs",
]


def initial_state(scenario: Scenario, model: Model) -> np.ndarray:
    """The scenario's initial state (nx,): laid along its path (``s_head``) or straight.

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
        Mine layout under the top view and the animation (:mod:`chs_ocp.viz.topview`).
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


PREVIOUS_RESULT_FILES = ("result.npz", "summary.json", "*.png", "animation.gif",
                         "linear_*.mat", "linear_*.json")
"""What a run writes into its directory (besides the inputs, rewritten every run)."""


def previous_result_files(out_dir: str | os.PathLike) -> dict[Path, int]:
    """The files of an older run in ``out_dir`` with their modification times [ns]: only a
    directory holding a ``summary.json`` is a result directory, and only files of the names a
    run writes count (:data:`PREVIOUS_RESULT_FILES`)."""
    out = Path(out_dir)
    if not (out / "summary.json").is_file():
        return {}
    return {f: f.stat().st_mtime_ns for pattern in PREVIOUS_RESULT_FILES
            for f in out.glob(pattern) if f.is_file()}


def remove_stale(previous: dict[Path, int]) -> list[Path]:
    """Remove the files of :func:`previous_result_files` that the new run did not rewrite, so
    that no figure of an older run is left beside the new summary.

    Returns
    -------
    list of Path
        The files removed.
    """
    stale = [f for f, mtime in previous.items() if f.is_file() and f.stat().st_mtime_ns == mtime]
    for file in stale:
        file.unlink()
    return stale


def model_options(model: Model) -> dict[str, Any]:
    """The model options as JSON-able data (as ``simulate`` stores them)."""
    return {k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(model.options).items()}
