"""Run kind ``feasibility``: can the scenario's train make the ``[feasibility]`` turn?

The necessary condition (:func:`chs_ocp.mine.feasibility.analyse_turn`) first; if it does not
exclude the turn and ``plan`` is on, the scenario's ``[ocp]`` turn planned by continuation from
openings of ``plan_from_width`` (:func:`chs_ocp.runs.plan.plan_by_continuation`) as the
sufficient side.

Writes ``verdict.json`` (:meth:`chs_ocp.mine.feasibility.FeasibilityResult.to_dict`),
``feasibility.png`` (the worst pose and the bounds per heading), ``result.npz`` and
``summary.json`` (the verdict and its bounds as metrics, the scenario, the model and the mine)
and, with a maneuver, ``maneuver/`` (its result files, figures and animation).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from chs_ocp.mine.feasibility import analyse_turn
from chs_ocp.mine.layout import COUNT_KEYS, MineLayout
from chs_ocp.mine.pose_search import Link
from chs_ocp.physics.model import Model
from chs_ocp.runs.common import background, mine_metadata, model_options, write_outputs
from chs_ocp.runs.plan import continuation_start, in_layout, plan_by_continuation
from chs_ocp.runs.scenario import Scenario
from chs_ocp.sim.results import Result, atomic_write_bytes
from chs_ocp.viz.feasibility import feasibility_figure

__all__ = ["FIGURE_FILE", "MANEUVER_DIR", "VERDICT_FILE", "check_openings", "run_feasibility"]

VERDICT_FILE = "verdict.json"
FIGURE_FILE = "feasibility.png"
MANEUVER_DIR = "maneuver"


def _plan(scenario: Scenario, model: Model, out: Path,
          progress: Callable[..., None] | None) -> dict[str, Any] | str:
    """The maneuver of the sufficient side, written into ``out``: its summary, or why there is
    none (a sentence)."""
    options, layout = scenario.feasibility, scenario.mine
    table = scenario.path_table
    if scenario.ocp is None or table is None or "entry" not in table:
        return ("no maneuver planned: the scenario has no [ocp] turn and [path] from an entry "
                "into a crosscut")
    for key in ("entry", "crosscut", "side"):
        if table[key] != getattr(options, key):
            raise scenario.error(f"path.{key}", f"the planned path must make the "
                                 f"[feasibility] turn: path.{key} = {table[key]!r}, "
                                 f"feasibility.{key} = {getattr(options, key)!r}")
    easy = continuation_start(layout, options.plan_from_width)
    plan = plan_by_continuation(in_layout(scenario, easy), layout, steps=options.plan_steps,
                                progress=progress)
    steps = plan.summary()
    if not plan.accepted:
        return f"no maneuver found: {plan.message} (steps: {steps})"
    last = plan.steps[-1]
    write_outputs(last.result, model, out, background=background(scenario))
    return {"final_time_s": last.result.metrics["final_time_s"],
            "min_clearance_m": last.check["min_clearance_m"],
            "min_dolly_margin_m": last.check["min_dolly_margin_m"],
            "directory": MANEUVER_DIR, "continuation": steps}


def check_openings(scenario: Scenario, layout: MineLayout, model: Model) -> None:
    """Every MBC must fit the openings it drives in.

    Raises
    ------
    ScenarioError
        ``mine.entry_width`` or ``mine.crosscut_width`` narrower than the widest MBC.
    """
    widest = max(m.body_width for m in model.params.mbcs)
    for key in ("entry_width", "crosscut_width"):
        width = getattr(layout, key)
        if width <= widest:
            raise scenario.error(f"mine.{key}", f"{width:g} m is narrower than an MBC "
                                                f"(body_width {widest:g} m): no train fits")


def run_feasibility(scenario: Scenario, out_dir: str | os.PathLike, model: Model | None = None,
                    progress: Callable[..., None] | None = None) -> Result:
    """Analyse the ``[feasibility]`` turn of the scenario's ``[mine]`` for its train.

    Parameters
    ----------
    scenario : Scenario
        With ``[mine]`` and ``[feasibility]``.
    out_dir : str or os.PathLike
        Output directory.
    model : Model, optional
        The scenario's model, if loaded.
    progress : callable, optional
        ``progress("pig i", "h deg", lower=, upper=)`` after each pig heading, and
        ``progress(text)`` at each stage of the plan.

    Returns
    -------
    Result
        ``kind = "feasibility"``; metrics ``verdict``, ``necessary_margin_lower_m``,
        ``necessary_margin_upper_m`` and, when excluded, the certificate's heading and
        binding body; ``message`` the verdict's reason.

    Raises
    ------
    ScenarioError
        No ``[mine]`` or ``[feasibility]``; an intersection that does not exist; openings
        narrower than an MBC; a turn into the barrier.
    """
    options, layout = scenario.feasibility, scenario.mine
    if options is None:
        raise scenario.error("feasibility", "missing table (needed for run = 'feasibility')")
    if layout is None:
        raise scenario.error("mine", "missing table (a feasibility analysis needs a mine)")
    for key, counter in COUNT_KEYS.items():
        count = getattr(layout, counter)
        if getattr(options, key) > count:
            raise scenario.error(f"feasibility.{key}", f"no {key} {getattr(options, key)}: "
                                 f"the mine has {count} (mine.{counter})")
    if (options.side == "left" and options.entry == layout.n_entries) or (
            options.side == "right" and options.entry == 1):
        raise scenario.error("feasibility.side", f"a {options.side} turn from entry "
                             f"{options.entry} leads into the barrier")
    model = scenario.load_model() if model is None else model
    check_openings(scenario, layout, model)
    start = time.perf_counter()
    report = None if progress is None else (
        lambda pig, deg, b: progress(f"pig {pig}", f"{deg:.1f} deg", lower=b.lower,
                                     upper=b.upper))
    verdict = analyse_turn(layout, model.params, options, progress=report)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if verdict.verdict == "undecided" and options.plan:
        maneuver = _plan(scenario, model, out / MANEUVER_DIR, progress)
        if isinstance(maneuver, str):
            verdict = dataclasses.replace(verdict, reason=f"{verdict.reason}; {maneuver}")
        else:
            verdict = verdict.with_maneuver(maneuver)
    wall = time.perf_counter() - start
    data = verdict.to_dict()
    atomic_write_bytes(out / VERDICT_FILE,
                       json.dumps(_finite(data), indent=1, allow_nan=False).encode())
    links = {a.pig: Link.of(model.params, a.pig) for a in verdict.links}
    fig = feasibility_figure(verdict, layout, links, options.entry, options.crosscut)
    fig.savefig(out / FIGURE_FILE, dpi=110)
    plt.close(fig)
    if verdict.maneuver is not None:
        metrics_maneuver = {"maneuver_time_s": verdict.maneuver["final_time_s"],
                            "maneuver_clearance_m": verdict.maneuver["min_clearance_m"]}
    else:
        metrics_maneuver = {}
    metrics: dict[str, Any] = {"verdict": verdict.verdict, **metrics_maneuver,
                               "necessary_margin_lower_m": _finite(verdict.lower),
                               "necessary_margin_upper_m": _finite(verdict.upper)}
    if verdict.certificate is not None:
        metrics["certificate_heading_deg"] = verdict.certificate["heading_deg"]
        metrics["binding_body"] = verdict.certificate["binding_body"]
    result = Result(t=np.zeros(1), x=np.zeros((1, 0)), u=np.zeros((1, 0)), state_names=(),
                    input_names=(), success=True, message=verdict.reason, kind="feasibility",
                    metrics=metrics, stats={"wall_time_s": wall},
                    metadata={"scenario": scenario.to_dict(),
                              "model_options": model_options(model),
                              "model_name": model.params.name,
                              "model_file": str(model.params.source),
                              "mine": mine_metadata(layout),
                              "files": [VERDICT_FILE, FIGURE_FILE]})
    result.save(out)
    return result


def _finite(value: Any) -> Any:
    """``inf`` (no heading examined) as None, through dicts and lists: JSON has no inf."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value
