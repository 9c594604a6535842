"""The main-job tests' run of a scenario through the command line (:func:`run_job`), and its
exact clearances recomputed independently with shapely (GEOS distances,
:func:`shapely_clearances`).

The MBC footprints come from the poses, each pig from its two
ends, the rear pin of MBC i (``rear_pin_offset`` behind its centre) and the dolly on MBC i+1
at the recorded ``e_D``; the pig is the ``pig.length x pig.width`` bar between them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
from shapely.geometry import Polygon

from chs_ocp.cli import main
from chs_ocp.runs.scenario import Scenario, load_scenario
from chs_ocp.sim.results import Result, load_result


class Job(NamedTuple):
    """One run of a scenario: exit code, output directory, the result loaded back from it,
    its ``summary.json`` and the scenario."""

    code: int
    out: Path
    result: Result
    summary: dict
    scenario: Scenario


def run_job(scenario_file: Path, sets: dict, out: Path) -> Job:
    """``chs-ocp run scenario_file --out out --quiet --set key=value ...``, read back (the
    summary must be standard JSON: no NaN or Infinity)."""
    argv = ["run", str(scenario_file), "--out", str(out), "--quiet"]
    for key, value in sets.items():
        argv += ["--set", f"{key}={value}"]
    code = main(argv)

    def refuse(name):
        raise ValueError(f"summary.json: non-standard JSON constant {name}")

    summary = json.loads((out / "summary.json").read_text(), parse_constant=refuse)
    return Job(code, out, load_result(out), summary, load_scenario(scenario_file, sets))


def rectangle(centre, angle: float, length: float, width: float) -> Polygon:
    """The ``length x width`` rectangle at ``centre`` turned by ``angle`` [rad]."""
    u = np.array([math.cos(angle), math.sin(angle)]) * length / 2
    n = np.array([-math.sin(angle), math.cos(angle)]) * width / 2
    c = np.asarray(centre, dtype=float)
    return Polygon([c + u + n, c - u + n, c - u - n, c + u - n])


def shapely_clearances(result: Result, scenario: Scenario) -> tuple[np.ndarray, float]:
    """Clearance (n, N + n_pig) of MBCs 1..N and pigs 1..n_pig to the nearest pillar or
    barrier of the scenario's mine, and the largest loop-closure error of the pigs (the
    distance from pin to dolly minus the pig length) [m]."""
    params = scenario.load_model().params
    n = params.n_mbc
    obstacles = [Polygon(v) for v in scenario.mine.obstacles()]
    pose = np.stack([np.column_stack([result.state(f"{c}_{i}") for c in ("X", "Y", "theta")])
                     for i in range(1, n + 1)], axis=1)  # (samples, N, 3)
    clearance = np.empty((result.t.size, n + params.n_pig))
    closure = 0.0
    for k, q in enumerate(pose):
        bodies = [rectangle(q[i, :2], q[i, 2], m.body_length, m.body_width)
                  for i, m in enumerate(params.mbcs)]
        for j in range(params.n_pig):
            front, rear = q[j], q[j + 1]
            pin = front[:2] - params.mbcs[j].rear_pin_offset * np.array(
                [math.cos(front[2]), math.sin(front[2])])
            dolly = rear[:2] + result.outputs[f"e_D_{j + 2}"][k] * np.array(
                [math.cos(rear[2]), math.sin(rear[2])])
            axis = pin - dolly
            closure = max(closure, abs(math.hypot(*axis) - params.pig.length))
            bodies.append(rectangle((pin + dolly) / 2, math.atan2(axis[1], axis[0]),
                                    params.pig.length, params.pig.width))
        clearance[k] = [min(body.distance(o) for o in obstacles) for body in bodies]
    return clearance, closure
