"""The main job (20 ft openings, the planned maneuver tracked) on floors the NMPC does not know.

One closed-loop run of ``problems/crosscut_turn.toml`` per floor: the plant's terrain keys set
30 % below and above the model file's (the controller, and the plan, keep the file's values),
and issue 13's milder and three-key floors. Every run is reported with what decides whether
the turn was made: route completed, the exact minimum clearance (the NMPC keeps 0.15 m at its
nodes; the job must keep 0.1 m in the plant), how closely the plan was tracked, how long
a track was at its speed or traction limit, and when the NMPC held the train because an MBC
had strayed from its plan (``plan_deviation_max``).

    python problems/crosscut_turn_mismatch.py [--out DIR] [--floors NAME ...]

Writes ``crosscut_turn_mismatch.json`` and ``.md`` into ``results/reference/`` (or ``--out``),
rewritten after every run, so that an interrupted run keeps the floors it has.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from chs_ocp.runs.mpc import run_mpc
from chs_ocp.runs.scenario import load_scenario
from chs_ocp.sim.results import atomic_write_bytes, software_versions

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "problems" / "crosscut_turn.toml"
REQUIRED = 0.1
"""Clearance the main job must keep [m]."""

FLOORS: dict[str, dict[str, float]] = {
    "nominal": {},
    "nominal, plan at full speed": {"mpc.plan_rate": 1.0},
    "mu_y = 0.35": {"model.terrain.mu_y": 0.35},
    "mu_y = 0.65": {"model.terrain.mu_y": 0.65},
    "phi = 21": {"model.terrain.friction_angle_deg": 21.0},
    "phi = 39": {"model.terrain.friction_angle_deg": 39.0},
    "K = 0.0175": {"model.terrain.shear_modulus": 0.0175},
    "K = 0.0325": {"model.terrain.shear_modulus": 0.0325},
    "milder (issue 13)": {"model.terrain.mu_y": 0.65, "model.terrain.friction_angle_deg": 27.0,
                          "model.terrain.shear_modulus": 0.033},
    "three keys (issue 13)": {"model.terrain.mu_y": 0.72,
                              "model.terrain.friction_angle_deg": 21.0,
                              "model.terrain.shear_modulus": 0.033},
}
"""Plant floors: ``--set`` keys per row (the model file: mu_y 0.5, phi 30 deg, K 0.025 m);
one row runs the plan at full speed (``plan_rate = 1``, the scenario's 0.9) on the nominal
floor."""


def _row(name: str, sets: dict[str, float]) -> dict:
    scenario = load_scenario(SCENARIO, {"mpc.compile": "none", **sets})
    start = time.perf_counter()
    result = run_mpc(scenario)
    m = result.metrics
    settled = result.t > 10.0
    error = np.column_stack([result.outputs[f"plan_error_{i}"] for i in (1, 2, 3)])
    clearance = np.column_stack([v for k, v in result.outputs.items()
                                 if k.startswith("clearance_")]).min(axis=1)
    worst = int(np.argmin(clearance))
    return {
        "floor": name, "sets": sets, "success": bool(result.success),
        "message": result.message, "route_completed": m["route_completed"],
        "min_clearance_m": m["min_clearance_m"],
        "min_clearance_at_s": float(result.t[worst]),
        "plan_error_at_min_clearance_m": float(error[worst].max()),
        "clear": m["min_clearance_m"] >= REQUIRED,
        "plan_rms_error_after_10s_m": float(np.sqrt(np.mean(error[settled] ** 2))),
        "plan_max_error_after_10s_m": float(error[settled].max()),
        "plan_delay_s": m["plan_delay_s"],
        "time_at_track_speed_limit_s": m["time_at_track_speed_limit_s"],
        "time_at_traction_limit_s": m["time_at_traction_limit_s"],
        "min_dolly_margin_m": m["min_dolly_margin_m"],
        "halted": m["halted"],
        "fallbacks": m["fallbacks"], "solve_median_ms": 1e3 * m["solve_time_s"]["median"],
        "wall_time_s": time.perf_counter() - start,
    }


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    return f"{value:.{digits}f}"


def _held(halted: str | None) -> str:
    """When the NMPC held the train (``halted`` begins ``"at t = 72.8 s, ..."``), or -."""
    return "-" if not halted else halted.split(",")[0].removeprefix("at ")


def _markdown(rows: list[dict]) -> str:
    lines = [
        "| plant floor | route completed | min clearance [m] | plan error RMS / max, t > 10 s "
        "[m] | delay [s] | at track-speed / traction limit [s] | plan held | fallbacks |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        clearance = _fmt(r["min_clearance_m"])
        if not r["clear"]:
            clearance = f"**{clearance}**"
        lines.append(
            f"| {r['floor']} | {_fmt(r['route_completed'])} | {clearance} | "
            f"{_fmt(r['plan_rms_error_after_10s_m'])} / {_fmt(r['plan_max_error_after_10s_m'])}"
            f" | {_fmt(r['plan_delay_s'], 1)} | {_fmt(r['time_at_track_speed_limit_s'], 1)} / "
            f"{_fmt(r['time_at_traction_limit_s'], 1)} | {_held(r['halted'])} | "
            f"{r['fallbacks']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "reference")
    parser.add_argument("--floors", nargs="+", choices=list(FLOORS), default=list(FLOORS))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    for name in args.floors:
        rows.append(_row(name, FLOORS[name]))
        r = rows[-1]
        print(f"{name:24s} completed {r['route_completed']!s:5s} clearance "
              f"{r['min_clearance_m']:.3f} m  ({r['wall_time_s']:.0f} s)", flush=True)
        data = {"scenario": str(SCENARIO.relative_to(ROOT)), "required_clearance_m": REQUIRED,
                "software": software_versions(), "rows": rows}
        atomic_write_bytes(args.out / "crosscut_turn_mismatch.json",
                           json.dumps(data, indent=1).encode())
        atomic_write_bytes(args.out / "crosscut_turn_mismatch.md", _markdown(rows).encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
