"""Closed-loop NMPC of the main job: solve times, tracking and clearance (issue 5 item 4).

Every row is one full closed-loop run of ``problems/crosscut_turn_10m.toml`` (the 3-MBC train
through the 90 deg turn, 0.2 s period, 4 s horizon, measurement noise as in the file) on the
full nonlinear plant; the rows are the listed cases of one sweep (:mod:`chs_ocp.sweep`), run
one after the other by default (``--workers 1``) on the same machine:

- the controllers side by side: centralized (IPOPT to convergence), centralized real-time
  iteration (one ``sqpmethod`` step with OSQP per period), decentralized (one IPOPT agent per
  MBC, Jacobi iteration on the shared predictions), each in CasADi's virtual machine and the
  first two also JIT-compiled (``-O1``) when a C compiler exists;
- the centralized controller on a plant whose ``mu_y``, ``phi`` and ``K`` are 30% below and
  above the model file's (the controller keeps the nominal values).

Solve times are per control period (all agents of the period, summed: the sequential cost on
one core); median, 95th percentile and maximum over the run; the whole step adds the reference,
the separating lines and the bookkeeping. Targets (DESIGN.md, issue 5):
centralized median <= 20 ms and max <= 100 ms, RTI median <= 5 ms, every body clear of the
pillars with nominal terrain and with +-30% mismatch.

Run ``python benchmarks/bench_mpc.py`` (writes ``results/benchmarks/mpc.{json,md,meta.json}``;
about 10 min on a 2-core machine).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import common

from chs_ocp.runs.scenario import load_scenario
from chs_ocp.runs.sweep_table import SweepSpec
from chs_ocp.sim.results import load_result
from chs_ocp.sweep.engine import run_sweep
from chs_ocp.sweep.execute import FINISHED

SCENARIO = common.REPO_ROOT / "problems" / "crosscut_turn_10m.toml"
COLUMNS = (
    common.Column("controller", "controller"),
    common.Column("compile", "code"),
    common.Column("plant", "plant"),
    common.Column("success", "success"),
    common.Column("min_clearance_m", "min clearance [m]", ".3f"),
    common.Column("max_lateral_m", "max lateral [m]", ".3f"),
    common.Column("rms_lateral_m", "RMS lateral [m]", ".4f"),
    common.Column("rms_lateral_after_10s_m", "RMS lateral t>10 s [m]", ".4f"),
    common.Column("min_dolly_margin_m", "min dolly margin [m]", ".3f"),
    common.Column("median_ms", "median [ms]", ".2f"),
    common.Column("p95_ms", "p95 [ms]", ".2f"),
    common.Column("max_ms", "max [ms]", ".1f"),
    common.Column("max_after_first_ms", "max after the first [ms]", ".1f"),
    common.Column("step_median_ms", "whole step median [ms]", ".2f"),
    common.Column("median_iterations", "median iter.", ".0f"),
    common.Column("fallbacks", "fallbacks", "d"),
    common.Column("route_completed", "route"),
    common.Column("traction_s", "at traction limit [s]", ".1f"),
    common.Column("track_speed_s", "at track-speed limit [s]", ".1f"),
    common.Column("build_s", "build [s]", ".1f"),
)
CONTROLLERS = {
    "centralized": {"mpc.structure": "centralized"},
    "centralized RTI": {"mpc.structure": "centralized", "mpc.rti": True},
    "decentralized": {"mpc.structure": "decentralized"},
    "centralized fatrop": {"mpc.structure": "centralized", "mpc.solver": "fatrop"},
    "centralized dynamic": {"mpc.structure": "centralized", "mpc.prediction": "dynamic"},
}
FLOORS = {
    "three-key floor": {"terrain.mu_y": 0.72, "terrain.friction_angle_deg": 21.0,
                        "terrain.shear_modulus": 0.033},
    "milder floor": {"terrain.mu_y": 0.65, "terrain.friction_angle_deg": 27.0,
                     "terrain.shear_modulus": 0.033},
}
"""Floors the controller does not know (issue 13): on the first the chain holds no steady 8 m
turn; both predictions run on both."""
TERRAIN = {"mu_y": "terrain.mu_y", "phi": "terrain.friction_angle_deg",
           "K": "terrain.shear_modulus"}


def _case(controller: str, compile_mode: str, plant: dict[str, float]) -> dict[str, Any]:
    """The scenario keys of one row: the controller's options and the plant's floor."""
    return {**CONTROLLERS[controller], "mpc.compile": compile_mode,
            **{f"model.{key}": value for key, value in plant.items()}}


def _row(job: tuple[str, str, dict[str, float]], record: dict[str, Any],
         directory: Path) -> dict[str, Any]:
    """A row from a case's record (its summary's metrics) and its saved outputs."""
    controller, compile_mode, plant = job
    m = record["metrics"]
    rms_after = float("nan")
    if record["status"] in FINISHED:
        res = load_result(directory)
        after = res.t > 10.0
        rms_after = max(float((res.outputs[f"ey_{i}"][after] ** 2).mean() ** 0.5)
                        if after.any() else float("nan") for i in (1, 2, 3))
    return {
        "controller": controller, "compile": compile_mode,
        "plant": next((name for name, floor in FLOORS.items() if floor == plant), None)
        or ", ".join(f"{k} = {v:.4g}" for k, v in plant.items()) or "nominal",
        "success": record["success"], "min_clearance_m": m.get("min_clearance_m"),
        "max_lateral_m": m.get("max_lateral_offset_m.max"),
        "rms_lateral_m": m.get("rms_lateral_offset_m.max"),
        "rms_lateral_after_10s_m": rms_after,
        "min_dolly_margin_m": m.get("min_dolly_margin_m"),
        "median_ms": 1e3 * m.get("solve_time_s.median", float("nan")),
        "p95_ms": 1e3 * m.get("solve_time_s.p95", float("nan")),
        "max_ms": 1e3 * m.get("solve_time_s.max", float("nan")),
        "max_after_first_ms": 1e3 * m.get("solve_time_after_first_s.max", float("nan")),
        "step_median_ms": 1e3 * m.get("step_time_s.median", float("nan")),
        "median_iterations": m.get("iterations.median"), "fallbacks": m.get("fallbacks"),
        "build_s": m.get("build_time_s"), "message": record["message"],
        "route_completed": m.get("route_completed"),
        "traction_s": m.get("time_at_traction_limit_s"),
        "track_speed_s": m.get("time_at_track_speed_limit_s"),
    }


def run(jobs: list[tuple[str, str, dict[str, float]]], t_final: float | None, out: Path,
        workers: int, resume: bool) -> list[dict[str, Any]]:
    """The rows as one sweep of listed cases (``chs-ocp sweep``, one case per row)."""
    spec = SweepSpec(listed=tuple(_case(*job) for job in jobs))
    sets = {} if t_final is None else {"mpc.t_final": t_final}
    result = run_sweep(SCENARIO, spec, out, sets=sets, workers=workers, force=not resume,
                       note=print)
    return [_row(job, result.records[case["index"]], out / "cases" / case["key"])
            for job, case in zip(jobs, result.cases, strict=True)]


def _verdicts(rows: list[dict[str, Any]]) -> list[str]:
    def best(controller: str, key: str) -> float:
        return min(r[key] for r in rows if r["controller"] == controller
                   and r["plant"] == "nominal")

    dynamic = [r for r in rows if r["controller"] == "centralized dynamic"
               and r["plant"] == "nominal"]
    lines = [f"Target dynamic NMPC median <= 40 ms: {dynamic[0]['median_ms']:.1f} ms "
             f"({'met' if dynamic[0]['median_ms'] <= 40 else 'NOT met'}); max below the "
             f"0.2 s period: {dynamic[0]['max_ms']:.0f} ms "
             f"({'met' if dynamic[0]['max_ms'] < 200 else 'NOT met'}), after the first "
             f"(cold) period {dynamic[0]['max_after_first_ms']:.0f} ms "
             f"({'met' if dynamic[0]['max_after_first_ms'] < 200 else 'NOT met'})."
             ] if dynamic else []
    if not any(r["controller"] == "centralized RTI" for r in rows):
        return lines
    central, rti = best("centralized", "median_ms"), best("centralized RTI", "median_ms")
    central_max = best("centralized", "max_ms")
    clear = all(r["min_clearance_m"] >= 0.0 for r in rows)
    return [
        *lines,
        f"Target centralized median <= 20 ms: {central:.2f} ms "
        f"({'met' if central <= 20 else 'NOT met'}); max <= 100 ms: {central_max:.1f} ms "
        f"({'met' if central_max <= 100 else 'NOT met'}).",
        f"Target RTI median <= 5 ms: {rti:.2f} ms ({'met' if rti <= 5 else 'NOT met'}).",
        f"Every body clear of the pillars in every run: {'yes' if clear else 'NO'}.",
    ]


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``mpc.json``, ``mpc.md`` and ``mpc.meta.json``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``): ``--out``, ``--quick`` (a smoke
        test: 2 s runs of the centralized and RTI controllers, no compilation, no mismatch).
    """
    parser = common.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--prediction-rows", action="store_true",
                        help="only the rows of the dynamic-prediction comparison (issue 13)")
    parser.add_argument("--workers", type=int, default=1,
                        help="cases run at once (default 1: timings of one case per core "
                             "with the other core free)")
    parser.add_argument("--resume", action="store_true",
                        help="keep the cases finished by an earlier run (default: all anew)")
    args = parser.parse_args(argv)
    t_final = 2.0 if args.quick else None
    compiled = ["none"] if args.quick or common.c_compiler() is None else ["none", "jit"]
    jobs = [(c, mode, {}) for c in CONTROLLERS for mode in compiled
            if mode == "none" or c not in ("decentralized", "centralized fatrop")]
    if args.quick:
        jobs = [job for job in jobs if job[0] in ("centralized", "centralized RTI")]
    elif args.prediction_rows:
        fast = compiled[-1]
        jobs = [("centralized", fast, {}), ("centralized dynamic", fast, {}),
                ("centralized fatrop", "none", {})]
        jobs += [(c, fast, floor) for floor in FLOORS.values()
                 for c in ("centralized", "centralized dynamic")]
    else:
        jobs += [(c, compiled[-1], floor) for floor in FLOORS.values()
                 for c in ("centralized", "centralized dynamic")]
        nominal = load_scenario(SCENARIO).load_nominal_model().params.terrain.to_dict()
        for key in TERRAIN.values():
            field = key.split(".")[1]
            for factor in (0.7, 1.3):
                jobs.append(("centralized", "none", {key: factor * nominal[field]}))
    name = "mpc_prediction" if args.prediction_rows else "mpc"
    rows = run(jobs, t_final, Path(args.out) / f"{name}_sweep", args.workers, args.resume)
    notes = [
        "One full run of problems/crosscut_turn_10m.toml per row (150 s of simulated time, 750 "
        "control periods, measurement noise of the file), the rows the listed cases of one "
        f"sweep (results in {name}_sweep/, a case directory per row) on {args.workers} "
        "worker(s), each case its own chs-ocp process; solve times per control period, all "
        "agents summed.",
        "plant: terrain keys of the simulated plant that differ from the model file (the "
        "controller keeps the file's values); K = shear_modulus [m], phi in degrees.",
        *([] if args.quick else _verdicts(rows)),
    ]
    common.write_results(args.out, name, rows, COLUMNS, "Closed-loop NMPC",
                         {"quick": args.quick, "scenario": str(SCENARIO.name),
                          "jobs": [[c, m, p] for c, m, p in jobs]}, notes)
    return rows


if __name__ == "__main__":
    main()
