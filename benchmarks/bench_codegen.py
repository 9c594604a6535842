"""Compiled code, cached: compile time, cache-hit time and speed-up (issue 12 item 4).

Everything runs in one process (the cache hits also in new processes) with a fresh, empty
cache directory (``CHS_OCP_CACHE`` set to a temporary directory for the run), so that compile
times are cold:

- dynamics: ``xdot = f(x, u)`` with its forward derivative, as the simulator compiles it
  (:func:`chs_ocp.sim.codegen.compiled`), of one MBC and of the 3-MBC train (the train at
  -O0, -O1 (the default) and -O2): the first ``compiled()`` into the empty cache (generate,
  compile, load), a cache hit in a new process (median over repeats: generate the C, hash it,
  load the library), and the cost of one evaluation inside ``map(200)`` and of one Jacobian
  ``df/dx`` (the VM's is the SX Jacobian that cvodes builds today; the compiled one is
  assembled from the compiled forward derivative);
- simulation: the 3-MBC train through the turn of ``problems/open_loop_turn.toml``, 60 s, with
  cvodes (the default) and rk4 (20 substeps, 2.5 ms), ``SimOptions(compile="never")`` and
  ``"auto"`` (warm cache) side by side (interleaved repeats): median wall time of the whole
  ``simulate()`` call, real-time factors, the largest state difference between the two;
- NMPC: the main job's (``problems/crosscut_turn_10m.toml``) centralized program (ipopt) and its
  real-time iteration (sqpmethod), 20 s closed loops with ``mpc.compile = "none"`` and
  ``"auto"``: the extra build time of the first compiled run (its compilation) and of a run
  with a warm cache, and the median solve time per control period (median over repeats).

Run ``python benchmarks/bench_codegen.py`` (writes ``results/benchmarks/codegen.*``; about
4 min on a 2-core machine).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import common
import numpy as np

from chs_ocp import SimOptions, load_model, simulate
from chs_ocp.runs.common import initial_state
from chs_ocp.runs.mpc import run_mpc
from chs_ocp.runs.scenario import load_scenario
from chs_ocp.sim import codegen

MODELS = {"1 MBC": common.REPO_ROOT / "models" / "mbc_coal_dust.toml",
          "3-MBC train": common.REPO_ROOT / "models" / "chs_3mbc.toml"}
TURN = common.REPO_ROOT / "problems" / "open_loop_turn.toml"
MAIN_JOB = common.REPO_ROOT / "problems" / "crosscut_turn_10m.toml"
NMPC = {"NMPC centralized (ipopt)": {"mpc.structure": "centralized"},
        "NMPC centralized RTI (sqpmethod)": {"mpc.structure": "centralized", "mpc.rti": True}}

COLUMNS = (
    common.Column("case", "case"),
    common.Column("variant", "variant"),
    common.Column("operations", "operations", "d"),
    common.Column("compile_s", "compile [s]", ".2f"),
    common.Column("hit_ms", "cache hit [ms]", ".1f"),
    common.Column("measure", "measured"),
    common.Column("vm", "VM", ".4g"),
    common.Column("compiled", "compiled", ".4g"),
    common.Column("speedup", "speed-up", ".2f"),
    common.Column("rtf_vm", "real-time VM", ".0f"),
    common.Column("rtf_compiled", "real-time compiled", ".0f"),
    common.Column("max_diff", "max diff", ".1e"),
)

_HIT = """
import sys, time
import chs_ocp
from chs_ocp.sim.codegen import compiled
f = chs_ocp.load_model(sys.argv[1]).dynamics()
tic = time.perf_counter()
compiled(f, cache_dir=sys.argv[2], flags=tuple(sys.argv[3:]))
print(time.perf_counter() - tic)
"""
"""A new process: one cache hit of a model's dynamics (seconds on stdout)."""


def hit_in_new_process(model_file: Path, cache: Path, flags: tuple[str, ...],
                       repeats: int) -> float:
    """Median time [s] of a cache hit in a new Python process (model loading not timed)."""
    times = []
    for _ in range(repeats):
        out = subprocess.run([sys.executable, "-c", _HIT, str(model_file), str(cache), *flags],
                             capture_output=True, text=True, check=True)
        times.append(float(out.stdout.split()[-1]))
    return float(np.median(times))


def jacobian_function(f: ca.Function, sym: Callable) -> ca.Function:
    """``df/dx (x, u)`` built on symbols of ``sym`` (SX: CasADi's VM as cvodes builds it)."""
    x, u = sym("x", f.size1_in(0)), sym("u", f.size1_in(1))
    return ca.Function("df_dx", [x, u], [ca.jacobian(f(x, u), x)])


def dynamics_rows(label: str, flags: tuple[str, ...], cache: Path, repeats: int,
                  budget: float) -> list[dict[str, Any]]:
    """Compile, hit and evaluation rows of one model's dynamics at one set of flags."""
    model = load_model(MODELS[label])
    f = model.dynamics()
    tic = time.perf_counter()
    g = codegen.compiled(f, cache_dir=cache, flags=flags)
    compile_s = time.perf_counter() - tic
    hit = hit_in_new_process(MODELS[label], cache, flags, repeats)
    rng = np.random.default_rng(1)
    n = 200
    x = model.initial_state(speed=0.5)[:, None] + rng.normal(scale=0.05, size=(model.nx, n))
    u = rng.uniform(-1.0, 1.0, size=(model.nu, n))
    f_map, g_map = f.map(n), g.map(n)
    evals = common.timed_interleaved({"vm": lambda: f_map(x, u), "compiled": lambda: g_map(x, u)},
                                     repeats, budget, {"vm": 1e6 / n, "compiled": 1e6 / n})
    jac_vm, jac_c = jacobian_function(f, ca.SX.sym), jacobian_function(g, ca.MX.sym)
    x0, u0 = x[:, 0], u[:, 0]
    jacs = common.timed_interleaved({"vm": lambda: jac_vm(x0, u0),
                                     "compiled": lambda: jac_c(x0, u0)}, repeats, budget)
    variant = " ".join(flags)
    operations = int(f.n_instructions() + f.forward(1).n_instructions())
    return [
        {"case": f"dynamics {label}", "variant": variant, "operations": operations,
         "compile_s": compile_s, "hit_ms": 1e3 * hit, "measure": "f in map [µs/eval]",
         "vm": evals["vm"]["median"], "compiled": evals["compiled"]["median"],
         "speedup": evals["vm"]["median"] / evals["compiled"]["median"],
         "max_diff": float(np.max(np.abs(np.asarray(g_map(x, u)) - np.asarray(f_map(x, u))))),
         "timings": evals},
        {"case": f"Jacobian {label}", "variant": variant, "measure": "df/dx call [µs]",
         "vm": jacs["vm"]["median"], "compiled": jacs["compiled"]["median"],
         "speedup": jacs["vm"]["median"] / jacs["compiled"]["median"],
         "max_diff": float(np.max(np.abs(np.asarray(jac_c(x0, u0))
                                         - np.asarray(jac_vm(x0, u0))))),
         "timings": jacs},
    ]


def simulation_case(quick: bool) -> tuple[str, Any, np.ndarray, Any, float]:
    """(label, model, x0, controls, t_final) of the simulation rows."""
    if quick:
        model = load_model(MODELS["1 MBC"])
        return "1 MBC straight", model, model.initial_state(speed=0.5), [0.5, 0.5], 2.0
    scenario = load_scenario(TURN, {"simulate.t_final": 60.0})
    model = scenario.load_model()
    sim = scenario.simulate
    return ("3-MBC train, open_loop_turn", model, initial_state(scenario, model),
            scenario.controls_array(sim.dt, sim.t_final, model.nu), sim.t_final)


def simulation_rows(quick: bool, repeats: int) -> list[dict[str, Any]]:
    """VM against compiled simulate(), interleaved repeats, for cvodes and rk4."""
    label, model, x0, controls, t_final = simulation_case(quick)
    codegen.compiled(model.dynamics())  # warm the cache: the rows time cache hits
    rows = []
    for method, substeps in (("cvodes", None), ("rk4", 20)):
        walls: dict[str, list[float]] = {"never": [], "auto": []}
        results = {}
        for _ in range(repeats):
            for mode in walls:
                tic = time.perf_counter()
                results[mode] = simulate(model, x0, controls, t_final, method=method,
                                         options=SimOptions(compile=mode, substeps=substeps))
                walls[mode].append(time.perf_counter() - tic)
        vm, fast = (float(np.median(walls[m])) for m in ("never", "auto"))
        assert results["auto"].stats["compiled"] and results["never"].success
        rows.append({
            "case": f"simulate {label} {t_final:g} s", "variant": method + (
                f" ({substeps} substeps)" if substeps else ""),
            "measure": "simulate() [s]", "vm": vm, "compiled": fast, "speedup": vm / fast,
            "rtf_vm": t_final / vm, "rtf_compiled": t_final / fast,
            "max_diff": float(np.max(np.abs(results["auto"].x - results["never"].x))),
            "walls_s": walls, "success": results["auto"].success,
            "loop_s": {m: results[m].stats["wall_time_s"] for m in walls},
            "build_s": {m: results[m].stats["build_time_s"] for m in walls},
        })
    return rows


def nmpc_rows(repeats: int, t_final: float) -> list[dict[str, Any]]:
    """Build and median solve times of the main job's programs, VM against compiled."""
    rows = []
    for label, sets in NMPC.items():
        runs: dict[str, list[dict]] = {"none": [], "auto": []}
        for _ in range(repeats):
            for mode in runs:
                res = run_mpc(load_scenario(MAIN_JOB, {**sets, "mpc.compile": mode,
                                                       "mpc.t_final": t_final}))
                runs[mode].append(res.metrics)
        build = {m: [r["build_time_s"] for r in runs[m]] for m in runs}
        solve = {m: float(np.median([r["solve_time_s"]["median"] for r in runs[m]]))
                 for m in runs}
        vm_build = float(np.median(build["none"]))
        rows.append({
            "case": label, "variant": " ".join(codegen.DEFAULT_FLAGS),
            "compile_s": build["auto"][0] - vm_build,
            "hit_ms": 1e3 * (float(np.median(build["auto"][1:])) - vm_build),
            "measure": "median solve [ms]", "vm": 1e3 * solve["none"],
            "compiled": 1e3 * solve["auto"], "speedup": solve["none"] / solve["auto"],
            "build_s": build, "t_final_s": t_final,
        })
    return rows


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``codegen.json``, ``codegen.md`` and ``codegen.meta.json``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``): ``--out``, ``--quick`` (the
        one-MBC dynamics and a 2 s simulation only), ``--repeats``.

    Returns
    -------
    list of dict
        The rows written to ``codegen.json``.
    """
    args = common.base_parser(__doc__.splitlines()[0]).parse_args(argv)
    quick = args.quick
    repeats = args.repeats or (2 if quick else 3)
    if codegen.find_compiler() is None:
        raise SystemExit("bench_codegen: no C compiler ($CC, cc, gcc, clang): nothing to "
                         "measure")
    previous = os.environ.get(codegen.CACHE_ENV)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="chs-ocp-bench-cache-") as cache:
        os.environ[codegen.CACHE_ENV] = cache
        try:
            jobs = [("1 MBC", codegen.DEFAULT_FLAGS)]
            if not quick:
                jobs += [("3-MBC train", (flag,)) for flag in ("-O0", "-O1", "-O2")]
            for label, flags in jobs:
                rows += dynamics_rows(label, flags, Path(cache) / "-".join(flags), repeats,
                                      0.02 if quick else 0.2)
                print(f"{label} {' '.join(flags)}: compiled in {rows[-2]['compile_s']:.1f} s, "
                      f"hit {rows[-2]['hit_ms']:.0f} ms", flush=True)
            rows += simulation_rows(quick, repeats)
            print(f"simulation: speed-up {rows[-2]['speedup']:.2f} (cvodes), "
                  f"{rows[-1]['speedup']:.2f} (rk4)", flush=True)
            if not quick:
                rows += nmpc_rows(repeats, 20.0)
        finally:
            if previous is None:
                os.environ.pop(codegen.CACHE_ENV, None)
            else:
                os.environ[codegen.CACHE_ENV] = previous
    notes = [
        "compile: the first `compiled()` into an empty cache (generate C, compile, load), one "
        "sample; cache hit: the same call in a new process with the library in the cache "
        "(median); NMPC rows: the extra build time of the compiled program over the VM's, "
        "first run (compiling) and later runs (warm cache).",
        "VM / compiled: medians of interleaved repeats; speed-up = VM / compiled; real-time "
        "= simulated time / wall time of the whole `simulate()` call (including the build and "
        "the cache hit); max diff: largest difference of the compiled result from the VM's "
        "(function values, Jacobian entries, states).",
    ]
    meta = {"quick": quick, "repeats": repeats, "default_flags": list(codegen.DEFAULT_FLAGS),
            "turn": TURN.name, "main_job": MAIN_JOB.name}
    common.write_results(args.out, "codegen", rows, COLUMNS, "Compiled code, cached", meta,
                         notes)
    return rows


if __name__ == "__main__":
    main()
