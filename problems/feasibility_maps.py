"""Feasibility maps of the shipped 3-MBC train: opening width x corner cut, and x crosscut angle.

For every cell, the necessary condition of :func:`chs_ocp.mine.feasibility.analyse_turn`: the
least, over the pig headings of the turn, of the best clearance a link (MBC, pig, MBC) can
keep from the pillars, with its certified bounds. A cell whose upper bound is below 0 is a
turn that no motion of the train can make (certificate); below 0.1 m, not with the NMPC's
margin; above, the condition does not exclude it (a maneuver must still be planned).

    python problems/feasibility_maps.py cut     # width x corner cut (chamfer, both corners)
    python problems/feasibility_maps.py angle   # width x crosscut angle, left from entry 1
                                                # (turn = angle) and right from entry 2
                                                # (turn = 180 deg - angle)
    python problems/feasibility_maps.py times [--rows 0,0.5]   # minimum times over the cut
                                                # map's cells that it does not exclude

Writes ``results/reference/feasibility_<map>.json`` and ``.png`` (each cell as it finishes,
so an interrupted run keeps the cells it has).

``times``: for every corner cut, one continuation (:func:`chs_ocp.runs.plan.plan_through`,
the OCP of ``problems/crosscut_feasibility_cut.toml``: 80 intervals, 0.2 m at the nodes) from
10 m openings without cuts through the widths of the cut map from the widest down, each
warm-started from the last, stopping at the first plan whose re-simulation does not keep
0.1 m or at a width that the necessary condition excludes. A cell is the plan's minimum time
(re-simulated on the nominal model: at least 0.1 m from every pillar, dollies inside their
travel), "no plan" (the continuation's optimum failed its re-simulation), or excluded.
Several processes may run different ``--rows`` at once: the JSON is updated under a lock.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import math
import os
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from chs_ocp.config.model_file import load_params
from chs_ocp.config.params import ModelParams
from chs_ocp.mine.feasibility import SEARCH_BAND, FeasibilityOptions, analyse_turn
from chs_ocp.mine.layout import layout_from_dict
from chs_ocp.runs.plan import continuation_start, in_layout, plan_through
from chs_ocp.runs.scenario import load_scenario
from chs_ocp.sim.results import atomic_write_bytes

ROOT = Path(__file__).resolve().parent.parent
WIDTHS = (5.5, 6.096, 6.7, 7.3, 8.0)
ANGLE_WIDTHS = (6.096, 6.7, 7.3, 8.0)  # below 20 ft even the 90 deg turn is excluded
CUTS = (0.0, 0.5, 1.0, 1.5)
ANGLES = (45.0, 60.0, 75.0, 90.0)
OPTIONS = {"heading_step_deg": 2.0, "tolerance": 0.01, "margin": 0.1}


def _layout(width: float, angle: float, cut: float, crosscut: int = 2) -> dict:
    mine = {"entry_width": width, "crosscut_width": width, "pillar_length": 24.0,
            "pillar_width": 18.0, "crosscut_angle_deg": angle, "n_entries": 3,
            "n_crosscuts": 3}
    if cut:
        mine["corner_cuts"] = [{"entry": 1, "crosscut": crosscut, "size": cut}]
    return mine


def _cell(params: ModelParams, mine: dict, entry: int, side: str) -> dict:
    start = time.perf_counter()
    result = analyse_turn(layout_from_dict(mine), params,
                          FeasibilityOptions(entry=entry, crosscut=2, side=side, **OPTIONS))
    finite = math.isfinite(result.upper)  # inf: the pig fits an opening at every heading
    return {"mine": mine, "entry": entry, "side": side, "verdict": result.verdict,
            "lower_m": result.lower if finite else None,
            "upper_m": result.upper if finite else None,
            "certificate": result.certificate, "seconds": time.perf_counter() - start}


def _figure(cells: list[dict], widths: tuple, rows: tuple, row_key: str, row_label: str,
            path: Path) -> None:
    panels = sorted({(c["entry"], c["side"]) for c in cells})
    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 4.6), squeeze=False)
    for ax, (entry, side) in zip(axes[0], panels, strict=True):
        grid = np.full((len(rows), len(widths)), np.nan)
        for c in cells:
            if (c["entry"], c["side"]) == (entry, side):
                i = rows.index(c[row_key])
                value = c["upper_m"]
                grid[i, widths.index(c["mine"]["entry_width"])] = (
                    math.inf if value is None else value)
        image = ax.imshow(grid, origin="lower", cmap="RdYlGn", vmin=-0.5, vmax=0.5,
                          aspect="auto")
        for i, j in np.ndindex(grid.shape):
            if math.isinf(grid[i, j]):
                ax.text(j, i, "pig fits\nan opening", ha="center", va="center", fontsize=8)
            elif not math.isnan(grid[i, j]):
                label = ("no turn" if grid[i, j] < 0.0 else "< margin"
                         if grid[i, j] < OPTIONS["margin"] else "not excluded")
                loose = OPTIONS["margin"] + SEARCH_BAND  # the search stops at a pose this clear
                value = f"{grid[i, j]:+.2f} m" if grid[i, j] < loose else f"> {loose:.1f} m"
                ax.text(j, i, f"{value}\n{label}", ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(widths)), [f"{w:.1f} m\n({w / 0.3048:.0f} ft)" for w in widths])
        ax.set_yticks(range(len(rows)), [f"{r:g}" for r in rows])
        ax.set_xlabel("opening width (entries and crosscuts)")
        ax.set_ylabel(row_label)
        ax.set_title(f"entry {entry}, {side} turn into crosscut 2")
        fig.colorbar(image, ax=ax, label="best clearance at the worst pig heading, upper "
                                         "bound [m]")
    fig.suptitle("3-MBC train (models/chs_3mbc.toml): necessary condition of the turn")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


PLANNED = ROOT / "problems" / "crosscut_feasibility_cut.toml"
"""The scenario whose ``[ocp]`` plans every cell of the minimum-time map."""

ACCEPT = 0.1
"""Least re-simulated clearance of an accepted plan [m] (the NMPC's margin)."""


def _update(path: Path, cells: list[dict], key) -> list[dict]:
    """The map's JSON at ``path`` with ``cells`` replacing those of the same ``key``, written
    under a lock (other processes may be filling other rows); every cell."""
    lock_file = Path(tempfile.gettempdir()) / f"chs-ocp-{path.name}-{os.getuid()}.lock"
    with open(lock_file, "w") as lock:  # not beside the results: nothing left behind there
        fcntl.flock(lock, fcntl.LOCK_EX)
        old = json.loads(path.read_text())["cells"] if path.is_file() else []
        mine = {key(c) for c in cells}
        merged = [c for c in old if key(c) not in mine] + cells
        text = json.dumps({"scenario": str(PLANNED.relative_to(ROOT)), "accept_margin_m":
                           ACCEPT, "cells": merged}, indent=1, allow_nan=False, default=float)
        atomic_write_bytes(path, text.encode())
    return merged


def _times(rows: list[float] | None, out: Path) -> None:
    """The minimum-time map (module docstring)."""
    bounds = {(c["cut"], c["mine"]["entry_width"]): c["upper_m"] for c in json.loads(
        (out / "feasibility_cut.json").read_text())["cells"]}
    scenario = load_scenario(PLANNED)
    easy = in_layout(scenario, continuation_start(scenario.mine, 10.0))
    path = out / "feasibility_times.json"
    for cut in rows or CUTS:
        widths = [w for w in sorted(WIDTHS, reverse=True)
                  if bounds[(cut, w)] is None or bounds[(cut, w)] >= OPTIONS["margin"]]
        start = time.perf_counter()
        plan = plan_through(easy, [layout_from_dict(_layout(w, 90.0, cut)) for w in widths],
                            accept_margin=ACCEPT, progress=lambda text: print(text, flush=True))
        cells = [{"cut": cut, "entry_width": w, "excluded": True} for w in WIDTHS
                 if w not in widths]
        for step in plan.steps[1:]:
            cells.append({"cut": cut, "entry_width": step.layout.entry_width,
                          "excluded": False, "accepted": step.accepted,
                          "final_time_s": step.result.metrics["final_time_s"],
                          "resimulated_clearance_m": step.check["min_clearance_m"]})
        reached = {c["entry_width"] for c in cells}
        cells += [{"cut": cut, "entry_width": w, "excluded": False, "accepted": None}
                  for w in widths if w not in reached]  # after a step not accepted
        merged = _update(path, cells, key=lambda c: (c["cut"], c["entry_width"]))
        print(f"cut {cut:g}: {plan.message} ({time.perf_counter() - start:.0f} s)", flush=True)
        _time_figure(merged, out / "feasibility_times.png")


def _time_figure(cells: list[dict], path: Path) -> None:
    grid = np.full((len(CUTS), len(WIDTHS)), np.nan)
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    for c in cells:
        i, j = CUTS.index(c["cut"]), WIDTHS.index(c["entry_width"])
        if c["excluded"]:
            text = "excluded\n(necessary\ncondition)"
        elif c["accepted"] is None:
            text = "not planned\n(a wider\nstep failed)"
        elif not c["accepted"]:
            text = (f"no plan\n(re-simulated\n{c['resimulated_clearance_m']:+.2f} m)")
        else:
            grid[i, j] = c["final_time_s"]
            text = f"{c['final_time_s']:.1f} s\n({c['resimulated_clearance_m']:.2f} m)"
        ax.text(j, i, text, ha="center", va="center", fontsize=8, color="black")
    image = ax.imshow(grid, origin="lower", cmap="viridis_r", aspect="auto")
    low, high = np.nanmin(grid), np.nanmax(grid)
    for label in ax.texts:  # white on the dark (slow) end of the colour map
        j, i = (round(v) for v in label.get_position())
        if np.isfinite(grid[i, j]) and grid[i, j] > low + 0.6 * (high - low):
            label.set_color("white")
    ax.set_xticks(range(len(WIDTHS)), [f"{w:.1f} m\n({w / 0.3048:.0f} ft)" for w in WIDTHS])
    ax.set_yticks(range(len(CUTS)), [f"{r:g}" for r in CUTS])
    ax.set_xlabel("opening width (entries and crosscuts)")
    ax.set_ylabel("corner cut (chamfer at both corners) [m]")
    fig.colorbar(image, ax=ax, label="minimum time of the planned turn [s]")
    ax.set_title("3-MBC train, 90 deg left turn: minimum time (re-simulated clearance)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("map", choices=("cut", "angle", "times"))
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "reference")
    parser.add_argument("--replot", action="store_true",
                        help="only re-draw the figure from the map's JSON in --out")
    parser.add_argument("--widths", type=lambda t: [float(v) for v in t.split(",")],
                        help="recompute only these opening widths [m] (comma-separated), "
                             "replacing their cells in the map's JSON")
    parser.add_argument("--rows", type=lambda t: [float(v) for v in t.split(",")],
                        help="recompute only these corner cuts [m] or angles [deg]")
    args = parser.parse_args()
    if args.map == "times":
        if args.replot:
            _time_figure(json.loads((args.out / "feasibility_times.json").read_text())["cells"],
                         args.out / "feasibility_times.png")
        else:
            _times(args.rows, args.out)
        return
    params = load_params(ROOT / "models" / "chs_3mbc.toml")
    if args.map == "cut":
        jobs = [(_layout(w, 90.0, c), 1, "left", "cut", c) for c in CUTS for w in WIDTHS]
        widths, rows, row_label = WIDTHS, CUTS, "corner cut (chamfer at both corners) [m]"
    else:
        jobs = [(_layout(w, a, 0.0), e, s, "angle", a) for a in ANGLES for w in ANGLE_WIDTHS
                for e, s in ((1, "left"), (2, "right"))]
        widths, rows, row_label = ANGLE_WIDTHS, ANGLES, "crosscut angle [deg]"
    args.out.mkdir(parents=True, exist_ok=True)
    if args.replot:
        data = json.loads((args.out / f"feasibility_{args.map}.json").read_text())
        _figure(data["cells"], widths, rows, jobs[0][3], row_label,
                args.out / f"feasibility_{args.map}.png")
        return
    cells: list[dict] = []
    if args.widths or args.rows:  # keep the other cells of the map
        jobs = [j for j in jobs if (not args.widths or j[0]["entry_width"] in args.widths)
                and (not args.rows or j[4] in args.rows)]
        redone = {(j[0]["entry_width"], j[1], j[4]) for j in jobs}
        old = json.loads((args.out / f"feasibility_{args.map}.json").read_text())["cells"]
        cells = [c for c in old if (c["mine"]["entry_width"], c["entry"], c[jobs[0][3]])
                 not in redone] if jobs else old
    for mine, entry, side, key, value in jobs:
        cell = {**_cell(params, mine, entry, side), key: value}
        cells.append(cell)
        print(f"{key} {value:g} width {mine['entry_width']:.2f} entry {entry} {side}: "
              f"{cell['verdict']} [{cell['lower_m']}, {cell['upper_m']}] m "
              f"({cell['seconds']:.0f} s)", flush=True)
        text = json.dumps({"options": OPTIONS, "model": "models/chs_3mbc.toml",
                           "cells": cells}, indent=1, allow_nan=False, default=float)
        atomic_write_bytes(args.out / f"feasibility_{args.map}.json", text.encode())
        _figure(cells, widths, rows, key, row_label, args.out / f"feasibility_{args.map}.png")


if __name__ == "__main__":
    main()
