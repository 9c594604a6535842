"""Seed against relaxed contact formulation, side by side in one run (issue 12 items 2 and 5).

The 3-MBC train (``models/chs_3mbc.toml``) in both formulations (``[formulation] name``,
``docs/formulation.md``):

- **spectra**: the eigenvalues of ``d xdot / dx`` at straight running (0.5 m/s), a steady
  turn (R = 12 m), at rest with the tracks stopped and with the dollies in an end zone (the
  straight trim at ``e_D = 0.55 m``); the four fastest modes (a complex pair counts once), the
  largest real part and the linear RK4 step limit (:func:`chs_ocp.control.steady.rk4_step_limit`);
  the relaxed states are the seed's trims extended by the extra states' fixed points;
- **turn**: 60 s from straight running at 0.5 m/s (the seed's trim), the track speeds ramped
  linearly over the first 20 s to 0.5 m/s +- 4 % (right 0.52, left 0.48 on every MBC), then
  held. The input is a staircase of 0.2 s blocks, so that every run sees the same input: the
  rk4 runs use an output interval ``dt = 0.2 s`` with ``substeps = 0.2 s / step`` (steps 5, 10,
  20, 25, 40 ms), cvodes runs the same blocks at its default tolerances with ``dt = 0.05 s``
  (the simulator's default interval, four intervals per block) and with ``dt = 0.2 s``.
  Accuracy: the largest final-position error of any MBC against cvodes at reltol = abstol =
  1e-10 (``dt = 0.2 s``, compiled) of the same formulation; the reference's own error is
  estimated against a run at 1e-12. Time: the whole ``simulate()`` call (build, cache hit,
  stepping, outputs), median over interleaved repeats (one sample of every configuration per
  round), with compiled code (``SimOptions(compile="auto")``, warm cache) and CasADi's
  virtual machine (``compile="never"``);
- **scaling**: the cost of one evaluation of ``xdot = f(x, u)`` inside ``f.map(200)`` (VM)
  per MBC for N = 1, 2, 4, 8 (``n_mbc = N``), seed and relaxed interleaved.

Run ``python benchmarks/bench_formulation.py`` (writes ``results/benchmarks/formulation.*``;
about 5 min on a 2-core machine). ``--quick``: the turn with one MBC over 2 s, rk4 at 10 and
20 ms, N = 1, 2.
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import common
import numpy as np

from chs_ocp import Model, SimOptions, load_model, simulate
from chs_ocp.control.steady import rk4_step_limit
from chs_ocp.control.trim import Trim, TrimOptions, trim
from chs_ocp.sim import codegen
from chs_ocp.sim.results import atomic_write_json

MODEL_FILE = common.REPO_ROOT / "models" / "chs_3mbc.toml"
FORMULATIONS = ("seed", "relaxed")
SPEED = 0.5  # [m/s]
TURN_RADIUS = 12.0  # [m], the spectra's steady turn
END_ZONE_E_D = 0.55  # [m]
TURN_SPEEDS = (0.52, 0.48)  # [m/s], right and left track after the ramp
RAMP_S, BLOCK_S = 20.0, 0.2  # [s]
RK4_STEPS_MS = (5, 10, 20, 25, 40)
CVODES_DTS = (0.05, BLOCK_S)
CODES = {"compiled": "auto", "VM": "never"}
TEST_ACCURACY, RK4_ACCURACY = 1e-4, 1e-3  # [m]
REFERENCE = SimOptions(reltol=1e-10, abstol=1e-10, max_num_steps=1_000_000)
TIGHT = SimOptions(reltol=1e-12, abstol=1e-12, max_num_steps=1_000_000)

TURN_COLUMNS = (
    common.Column("formulation", "formulation"),
    common.Column("code", "code"),
    common.Column("method", "method"),
    common.Column("settings", "settings"),
    common.Column("dt", "dt [s]", ".2f"),
    common.Column("completed", "completed"),
    common.Column("wall_s", "wall [s]", ".3f"),
    common.Column("wall_iqr_s", "IQR [s]", ".3f"),
    common.Column("real_time_factor", "real-time factor", ".0f"),
    common.Column("final_pos_err_m", "final pos. err [m]", ".2e"),
    common.Column("final_pos_err_tight_m", "vs 1e-12 [m]", ".2e"),
    common.Column("steps", "steps", "d"),
    common.Column("rhs_evals", "RHS evals", "d"),
)
SPECTRUM_COLUMNS = (
    common.Column("state", "state"),
    common.Column("formulation", "formulation"),
    common.Column("nx", "nx", "d"),
    *(common.Column(f"mode_{k}", f"mode {k} [1/s]") for k in range(1, 5)),
    common.Column("max_real", "max Re [1/s]", ".3g"),
    common.Column("rk4_limit_ms", "RK4 limit [ms]", ".3g"),
)
SCALING_COLUMNS = (
    common.Column("n_mbc", "N", "d"),
    common.Column("formulation", "formulation"),
    common.Column("nx", "nx", "d"),
    common.Column("instructions", "SX instr.", "d"),
    common.Column("eval_us", "eval [µs]", ".4g"),
    common.Column("eval_iqr_us", "IQR [µs]", ".3g"),
    common.Column("per_mbc_us", "per MBC [µs]", ".3g"),
)


def load(formulation: str, n_mbc: int | None = None) -> Model:
    """The train of :data:`MODEL_FILE` in ``formulation``, optionally with ``n_mbc`` MBCs."""
    overrides: dict[str, Any] = {"formulation.name": formulation}
    if n_mbc is not None:
        overrides["n_mbc"] = n_mbc
    return load_model(MODEL_FILE, overrides=overrides)


# --- spectra -------------------------------------------------------------------------------


def stiff_states(seed: Model) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(name, x, u)`` of the four states of issue 12 (plant states of the seed)."""
    straight = trim(seed, SPEED)
    turn = trim(seed, SPEED, TURN_RADIUS)
    end_zone = trim(seed, SPEED, math.inf, TrimOptions(e_d=END_ZONE_E_D))
    return [(f"straight {SPEED:g} m/s", straight.x, straight.u),
            (f"turn R = {TURN_RADIUS:g} m", turn.x, turn.u),
            ("rest, tracks stopped", seed.initial_state(), np.zeros(seed.nu)),
            (f"end zone e_D = {END_ZONE_E_D:g} m", end_zone.x, end_zone.u)]


def eigenvalues(model: Model, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Eigenvalues (nx,) of ``d xdot / dx`` at ``(x, u)``, fastest first [1/s]."""
    z = ca.SX.sym("x", model.nx)
    jac = ca.Function("df_dx", [z], [ca.jacobian(model.dynamics()(z, u), z)])
    eigs = np.linalg.eigvals(np.asarray(jac(x), dtype=float))
    return eigs[np.argsort(-np.abs(eigs), kind="stable")]


def mode_label(lam: complex) -> str:
    """``-4.25e+03`` for a real eigenvalue, ``-10 ± 85j`` for a complex pair."""
    if lam.imag == 0.0:
        return f"{lam.real:.3g}"
    return f"{lam.real:.3g} ± {abs(lam.imag):.3g}j"


def spectrum_rows(models: dict[str, Model]) -> list[dict[str, Any]]:
    """One row per state and formulation: fastest modes, max real part, RK4 limit."""
    rows = []
    for state, x, u in stiff_states(models["seed"]):
        for name, model in models.items():
            eigs = eigenvalues(model, model.extend(x, u), u)
            modes = [lam for lam in eigs if lam.imag >= 0.0][:4]
            rows.append({
                "section": "spectrum", "state": state, "formulation": name, "nx": model.nx,
                **{f"mode_{k}": mode_label(lam) for k, lam in enumerate(modes, 1)},
                "fastest_modes": [[lam.real, lam.imag] for lam in modes],
                "spectral_radius": float(np.abs(eigs[0])),
                "max_real": float(eigs.real.max()),
                "rk4_limit_ms": 1e3 * rk4_step_limit(eigs),
            })
    return rows


# --- turn ----------------------------------------------------------------------------------


def turn_controls(start: np.ndarray, dt: float, t_final: float) -> np.ndarray:
    """Track speeds (n, 2N) on the grid ``k dt``: the 0.2 s staircase of the ramp from
    ``start`` (the straight trim's speeds) to :data:`TURN_SPEEDS`."""
    t = np.arange(round(t_final / dt)) * dt
    block = np.floor(t / BLOCK_S + 1e-9) * BLOCK_S
    share = np.clip(block / RAMP_S, 0.0, 1.0)[:, None]
    end = np.tile(TURN_SPEEDS, start.size // 2)
    return (1.0 - share) * start[None, :] + share * end[None, :]


def final_position_error(res, reference, n_mbc: int) -> float | None:
    """Largest distance of any MBC's final position from the reference's [m] (None if the
    run did not complete)."""
    if not res.success:
        return None
    diff = res.x[-1] - reference.x[-1]
    return float(max(np.hypot(diff[6 * j], diff[6 * j + 1]) for j in range(n_mbc)))


def configurations(rk4_steps_ms: tuple[int, ...]) -> list[dict[str, Any]]:
    """Method, substeps, output interval and code of every timed run of one formulation."""
    plans = [{"method": "cvodes", "settings": f"reltol = abstol = {SimOptions().reltol:g}",
              "dt": dt, "substeps": None} for dt in CVODES_DTS]
    plans += [{"method": "rk4", "settings": f"step {ms} ms", "dt": BLOCK_S,
               "substeps": round(BLOCK_S * 1e3 / ms), "step_ms": ms} for ms in rk4_steps_ms]
    return [{**plan, "code": code} for code in CODES for plan in plans]


def run_turn(model: Model, start: Trim, t_final: float, dt: float, method: str,
             options: SimOptions):
    """One ``simulate()`` call of the turn from ``start``, the seed's straight trim."""
    return simulate(model, model.extend(start.x, start.u), turn_controls(start.u, dt, t_final),
                    t_final, dt=dt, method=method, options=options)


def turn_rows(models: dict[str, Model], t_final: float, repeats: int,
              rk4_steps_ms: tuple[int, ...]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Timed runs of the turn (interleaved rounds) and the references' information."""
    starts = {name: trim(model.seed(), SPEED) for name, model in models.items()}
    references, info = {}, {}
    for name, model in models.items():
        tic = time.perf_counter()
        codegen.compiled(model.dynamics())  # warm the cache: the rows time cache hits
        warm = time.perf_counter() - tic
        reference, tight = (run_turn(model, starts[name], t_final, BLOCK_S, "cvodes", options)
                            for options in (REFERENCE, TIGHT))
        if not (reference.success and tight.success):
            raise RuntimeError(f"{name}: reference run failed: {reference.message}")
        references[name] = reference, tight
        info[name] = {"warm_cache_s": warm,
                      "reference_error_m": final_position_error(reference, tight, model.n_mbc)}
    plans = configurations(rk4_steps_ms)
    samples: dict[tuple[str, int], list] = {}
    for _ in range(repeats):
        for name, model in models.items():
            for k, plan in enumerate(plans):
                options = SimOptions(substeps=plan["substeps"], compile=CODES[plan["code"]])
                tic = time.perf_counter()
                res = run_turn(model, starts[name], t_final, plan["dt"], plan["method"],
                               options)
                samples.setdefault((name, k), []).append((time.perf_counter() - tic, res))
    rows = []
    for (name, k), runs in samples.items():
        plan, (reference, tight) = plans[k], references[name]
        walls = [wall for wall, _ in runs]
        res = runs[-1][1]
        counters = res.stats["integrator"]
        wall = common.summarize(walls)
        rows.append({
            "section": "turn", "formulation": name, **plan, "t_final_s": t_final,
            "completed": res.success, "stop_reason": res.stats["stop_reason"],
            "message": res.message, "compiled": res.stats["compiled"],
            "wall_s": wall["median"], "wall_iqr_s": wall["iqr"], "walls_s": walls,
            "real_time_factor": float(res.t[-1]) / wall["median"],
            "final_pos_err_m": final_position_error(res, reference, models[name].n_mbc),
            "final_pos_err_tight_m": final_position_error(res, tight, models[name].n_mbc),
            "steps": (counters.get("nsteps") if plan["substeps"] is None
                      else plan["substeps"] * res.stats["n_intervals"]),
            "rhs_evals": counters.get("nfevals"), "jacobians": counters.get("n_call_jacF"),
            "build_s": res.stats["build_time_s"],
        })
    return rows, info


# --- scaling -------------------------------------------------------------------------------


def scaling_rows(sizes: tuple[int, ...], repeats: int, budget: float) -> list[dict[str, Any]]:
    """VM cost of one dynamics evaluation in ``map(200)`` per MBC, seed and relaxed."""
    n_eval, rows = 200, []
    for n_mbc in sizes:
        fns, models = {}, {}
        for name in FORMULATIONS:
            model = models[name] = load(name, n_mbc)
            x = np.tile(model.initial_state(speed=SPEED)[:, None], (1, n_eval))
            u = np.tile(np.tile(TURN_SPEEDS, n_mbc)[:, None], (1, n_eval))
            f_map = model.dynamics().map(n_eval)
            fns[name] = lambda f_map=f_map, x=x, u=u: f_map(x, u)
        timings = common.timed_interleaved(fns, repeats, budget,
                                           dict.fromkeys(fns, 1e6 / n_eval))
        for name, model in models.items():
            stats = timings[name]
            rows.append({
                "section": "scaling", "n_mbc": n_mbc, "formulation": name, "nx": model.nx,
                "instructions": int(model.dynamics().n_instructions()),
                "eval_us": stats["median"], "eval_iqr_us": stats["iqr"],
                "per_mbc_us": stats["median"] / n_mbc, "timings": stats,
            })
    return rows


# --- verdicts and output -------------------------------------------------------------------


def _pick(turn: list[dict], **match) -> dict:
    """The turn row with these values."""
    return next(r for r in turn if all(r.get(k) == v for k, v in match.items()))


def _err(row: dict) -> float:
    """Final-position error of a turn row [m], inf if the run did not complete."""
    return math.inf if row["final_pos_err_m"] is None else row["final_pos_err_m"]


def _relaxed_rk4(turn: list[dict], tolerance: float) -> dict | None:
    """The relaxed, compiled rk4 row of the largest step within ``tolerance`` [m]."""
    rows = [r for r in turn if r["formulation"] == "relaxed" and r["code"] == "compiled"
            and r["method"] == "rk4" and _err(r) <= tolerance]
    return max(rows, key=lambda r: r["step_ms"], default=None)


def headline(turn: list[dict]) -> tuple[list[dict], str]:
    """Today's default (seed, VM, cvodes) next to the relaxed formulation with compiled code:
    cvodes (the default method) and rk4 at the largest step within the test accuracy."""
    old = _pick(turn, formulation="seed", code="VM", method="cvodes", dt=CVODES_DTS[0])
    rows = [{"role": "old: today's default", **old},
            {"role": "new: default method", **_pick(turn, formulation="relaxed",
                                                    code="compiled", method="cvodes",
                                                    dt=CVODES_DTS[0])}]
    best = _relaxed_rk4(turn, TEST_ACCURACY)
    if best is None:
        return rows, f"No relaxed rk4 step within {TEST_ACCURACY:.0e} m."
    rows.append({"role": "new: rk4, largest accurate step", **best})
    ratio = best["real_time_factor"] / old["real_time_factor"]
    return rows, (f"rk4 at {best['step_ms']} ms (the largest step within "
                  f"{TEST_ACCURACY:.0e} m), relaxed and compiled, is {ratio:.0f} times faster "
                  "than today's default.")


def verdicts(turn: list[dict], spectra: list[dict], scaling: list[dict]) -> list[dict]:
    """The issue's goals, judged on the rows of this run."""
    new_cv, new_cv_block = (_pick(turn, formulation="relaxed", code="compiled",
                                  method="cvodes", dt=dt) for dt in CVODES_DTS)
    largest = _relaxed_rk4(turn, RK4_ACCURACY)
    out = [common.verdict(
        f">= 100x real time, relaxed, default method (cvodes, default tolerances, dt = "
        f"{CVODES_DTS[0]:g} s) and compiled code, final position within {TEST_ACCURACY:.0e} m",
        new_cv["real_time_factor"] >= 100.0 and _err(new_cv) <= TEST_ACCURACY,
        f"{new_cv['real_time_factor']:.0f}x, {_err(new_cv):.2e} m (at dt = {BLOCK_S:g} s: "
        f"{new_cv_block['real_time_factor']:.0f}x, {_err(new_cv_block):.2e} m)")]
    out.append(common.verdict(
        f"RK4 at a fixed step >= 10 ms within {RK4_ACCURACY:.0e} m (relaxed)",
        largest is not None and largest["step_ms"] >= 10,
        "no measured step" if largest is None else
        f"largest step within {RK4_ACCURACY:.0e} m: {largest['step_ms']} ms "
        f"({_err(largest):.2e} m, {largest['real_time_factor']:.0f}x real time)"))
    relaxed_spectra = [r for r in spectra if r["formulation"] == "relaxed"]
    out.append(common.verdict(
        "relaxed spectra: no mode faster than 150 1/s, RK4 linear limit > 20 ms "
        "(docs/formulation.md)",
        all(r["spectral_radius"] < 150.0 and r["rk4_limit_ms"] > 20.0 for r in relaxed_spectra),
        "; ".join(f"{r['state']}: {r['spectral_radius']:.3g} 1/s, {r['rk4_limit_ms']:.3g} ms"
                  for r in relaxed_spectra)))
    per = {(r["formulation"], r["n_mbc"]): r["per_mbc_us"] for r in scaling}
    sizes = sorted({r["n_mbc"] for r in scaling})
    low, high = sizes[min(1, len(sizes) - 1)], sizes[-1]
    ratios = {name: per[name, high] / per[name, low] for name in FORMULATIONS}
    out.append(common.verdict(
        f"per-MBC cost flat in N: N = {high} within 2x of N = {low} (VM)",
        None if high == low else all(v <= 2.0 for v in ratios.values()),
        ", ".join(f"{name} {v:.2f}" for name, v in ratios.items())
        + f"; relaxed / seed at N = {high}: {per['relaxed', high] / per['seed', high]:.2f}"))
    return out


def note_lines(turn: list[dict], spectra: list[dict], scaling: list[dict], checks: list[dict],
               references: dict[str, dict], repeats: int, t_final: float) -> list[str]:
    """The markdown under the turn table: definitions, verdicts and the other tables."""
    top, summary = headline(turn)
    failed = [f"{r['formulation']} {r['code']} {r['method']} {r['settings']}: {r['message']}"
              for r in turn if not r["completed"]]
    return [
        f"Turn: {t_final:g} s from the seed's straight trim at {SPEED:g} m/s, track speeds "
        f"ramped over {RAMP_S:g} s to {TURN_SPEEDS[0]:g} / {TURN_SPEEDS[1]:g} m/s on every "
        f"MBC as a staircase of {BLOCK_S:g} s blocks (the same input in every run); rk4 with "
        f"dt = {BLOCK_S:g} s and substeps = dt / step; wall: the whole `simulate()` call, "
        f"median of {repeats} interleaved repeats; real-time factor = simulated time / wall; "
        "final pos. err: largest final-position error of any MBC against cvodes at "
        f"reltol = abstol = {REFERENCE.reltol:g}, dt = {BLOCK_S:g} s, of the same formulation "
        f"(vs 1e-12: against cvodes at {TIGHT.reltol:g}; — : the run did not complete); "
        "steps: cvodes' internal steps or the fixed steps.",
        "Error of the 1e-10 reference (against 1e-12): " + ", ".join(
            f"{name} {info['reference_error_m']:.1e} m" for name, info in references.items())
        + ".",
        *(["Did not complete: " + "; ".join(failed) + "."] if failed else []),
        "", *common.verdict_lines(checks), "",
        "### Old against new (rows of the table above)", "",
        common.markdown_table(top, (common.Column("role", "run"), *TURN_COLUMNS)), summary, "",
        "### Spectra of d xdot / dx (3-MBC train)", "",
        common.markdown_table(spectra, SPECTRUM_COLUMNS),
        "The four fastest modes by |lambda| (a complex pair once); RK4 limit: the largest "
        "linearly stable step (`rk4_step_limit`, eigenvalues with a positive real part "
        "ignored); relaxed: the seed's state extended by the extra states' fixed points.", "",
        "### Per-MBC cost of the dynamics (VM)", "",
        common.markdown_table(scaling, SCALING_COLUMNS),
        "eval: cost of one evaluation of `xdot = f(x, u)` inside `f.map(200)` (interleaved, "
        "median); per MBC = eval / N.",
    ]


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``formulation.json``, ``.md`` and ``.meta.json``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``): ``--out``, ``--quick``,
        ``--repeats``.

    Returns
    -------
    list of dict
        The rows written to ``formulation.json`` (``section``: ``"spectrum"``, ``"turn"``
        or ``"scaling"``).
    """
    args = common.base_parser(__doc__.splitlines()[0]).parse_args(argv)
    quick = args.quick
    repeats = args.repeats or (1 if quick else 3)
    n_turn, t_final = (1, 2.0) if quick else (None, 60.0)
    steps = (10, 20) if quick else RK4_STEPS_MS
    sizes = (1, 2) if quick else (1, 2, 4, 8)

    models = {name: load(name) for name in FORMULATIONS}
    spectra = spectrum_rows(models)
    print("spectra done", flush=True)
    turn, references = turn_rows({name: load(name, n_turn) for name in FORMULATIONS},
                                 t_final, repeats, steps)
    print("turn done", flush=True)
    scaling = scaling_rows(sizes, 3 if quick else 7, 0.02 if quick else 0.2)
    checks = verdicts(turn, spectra, scaling)
    notes = note_lines(turn, spectra, scaling, checks, references, repeats, t_final)
    meta = {"quick": quick, "repeats": repeats, "t_final_s": t_final, "rk4_steps_ms": steps,
            "sizes": sizes, "references": references,
            "targets": checks, "headline": headline(turn)[1],
            "reference": {"reltol": REFERENCE.reltol, "abstol": REFERENCE.abstol,
                          "dt": BLOCK_S}}
    label = "3-MBC train" if n_turn is None else f"{n_turn} MBC"
    paths = common.write_results(args.out, "formulation", turn, TURN_COLUMNS,
                                 f"Seed and relaxed formulation ({label}, {t_final:g} s turn)",
                                 meta, notes)
    rows = [*turn, *spectra, *scaling]
    atomic_write_json(paths["json"], rows)  # every section's rows; the table shows the turn
    return rows


if __name__ == "__main__":
    main()
