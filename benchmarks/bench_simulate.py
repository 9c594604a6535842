"""Real-time factor and accuracy of the simulator's methods (issue 2 item 8).

Cases (open loop, output/control interval 0.05 s):

- one MBC (``models/mbc_coal_dust.toml``), 60 s: accelerate from rest to 1 m/s (0-10 s),
  straight (10-25 s), turn (25-40 s), pivot on the spot (40-55 s), stop (55-60 s); every
  method: cvodes, idas (default tolerances 1e-8, as the tests use), rk4 (several substep
  counts, the default being 20 per interval = 2.5 ms), collocation (default 5 per interval);
- the 3-MBC train (``models/chs_3mbc.toml``), 60 s at 0.5 m/s: straight for 20 s, then a
  gentle turn of every MBC; cvodes and rk4.

Accuracy: the largest final-position error of any MBC against a cvodes reference with
``reltol = abstol = 1e-10``. Time: the whole ``simulate()`` call (integrator build, stepping
and output evaluation), median over repeats; real-time factor = simulated time / median.

Run ``python benchmarks/bench_simulate.py`` (writes ``results/benchmarks/simulate.*``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import common
import numpy as np

from chs_ocp import Model, SimOptions, load_model, simulate

DT = 0.05
REFERENCE = SimOptions(reltol=1e-10, abstol=1e-10, max_num_steps=100_000)

COLUMNS = (
    common.Column("model", "model"),
    common.Column("method", "method"),
    common.Column("settings", "settings"),
    common.Column("wall_s_median", "wall [s]", ".3f"),
    common.Column("wall_s_iqr", "IQR [s]", ".3f"),
    common.Column("real_time_factor", "real-time factor", ".0f"),
    common.Column("final_pos_err_m", "final pos. err [m]", ".2e"),
    common.Column("n_rhs_or_steps", "RHS evals / steps", "d"),
    common.Column("count_kind", "counted"),
)


@dataclass(frozen=True)
class Case:
    """A simulation to benchmark: model, initial state, per-interval inputs."""

    label: str
    model: Model
    x0: np.ndarray
    controls: np.ndarray
    t_final: float


def one_mbc_controls(t: np.ndarray) -> np.ndarray:
    """Track speeds (n, 2) of the one-MBC manoeuvre at the interval start times ``t``."""
    speed = np.minimum(t / 10.0, 1.0)
    right, left = speed.copy(), speed.copy()
    turn = (t >= 25.0) & (t < 40.0)
    right[turn], left[turn] = 1.15, 0.85
    pivot = (t >= 40.0) & (t < 55.0)
    right[pivot], left[pivot] = 0.3, -0.3
    stop = t >= 55.0
    right[stop], left[stop] = 0.0, 0.0
    return np.column_stack([right, left])


def train_controls(t: np.ndarray, n_mbc: int) -> np.ndarray:
    """Track speeds (n, 2N) of the train: 0.5 m/s straight, a gentle turn from 20 s on."""
    right = np.where(t >= 20.0, 0.52, 0.5)
    left = np.where(t >= 20.0, 0.48, 0.5)
    return np.tile(np.column_stack([right, left]), (1, n_mbc))


def cases(t_final: float) -> list[Case]:
    """The one-MBC manoeuvre and the 3-MBC train, both over ``t_final`` seconds."""
    t = np.arange(round(t_final / DT)) * DT
    one = load_model(common.REPO_ROOT / "models" / "mbc_coal_dust.toml")
    train = load_model(common.REPO_ROOT / "models" / "chs_3mbc.toml")
    return [
        Case("1 MBC", one, one.initial_state(), one_mbc_controls(t), t_final),
        Case("3-MBC train", train, train.initial_state(speed=0.5),
             train_controls(t, train.n_mbc), t_final),
    ]


def run(case: Case, method: str, options: SimOptions):
    """One ``simulate()`` call of ``case``; returns the result and its wall time [s]."""
    tic = time.perf_counter()
    res = simulate(case.model, case.x0, case.controls, case.t_final, dt=DT, method=method,
                   options=options)
    return res, time.perf_counter() - tic


def final_position_error(res, reference, n_mbc: int) -> float:
    """Largest distance between the final positions of any MBC in ``res`` and ``reference``."""
    diff = res.x[-1] - reference.x[-1]
    return float(max(np.hypot(diff[6 * j], diff[6 * j + 1]) for j in range(n_mbc)))


def work_count(res) -> tuple[int | None, str]:
    """RHS evaluations (adaptive methods) or internal steps (fixed-step methods) of a run."""
    stats = res.stats
    if stats["substeps"] is None:
        return stats["integrator"].get("nfevals"), "RHS evals"
    return stats["substeps"] * stats["n_intervals"], "steps"


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``simulate.json``, ``simulate.md`` and ``simulate.meta.json``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``): ``--out``, ``--quick``,
        ``--repeats``.

    Returns
    -------
    list of dict
        The rows written to ``simulate.json``.
    """
    args = common.base_parser(__doc__.splitlines()[0]).parse_args(argv)
    quick = args.quick
    repeats = args.repeats or (1 if quick else 3)
    t_final = 2.0 if quick else 60.0
    rk4_substeps = (20,) if quick else (10, 20, 40, 80)
    plans = {
        "1 MBC": [("cvodes", SimOptions()), ("idas", SimOptions())]
        + [("rk4", SimOptions(substeps=n)) for n in rk4_substeps]
        + [("collocation", SimOptions())],
        "3-MBC train": [("cvodes", SimOptions())]
        + [("rk4", SimOptions(substeps=n)) for n in rk4_substeps if n <= 40],
    }

    rows: list[dict[str, Any]] = []
    for case in cases(t_final):
        reference, ref_wall = run(case, "cvodes", REFERENCE)
        if not reference.success:
            raise RuntimeError(f"{case.label}: reference run failed: {reference.message}")
        for method, options in plans[case.label]:
            walls, loops = [], []
            for _ in range(repeats):
                res, wall = run(case, method, options)
                walls.append(wall)
                loops.append(res.stats["wall_time_s"])
            wall = common.summarize(walls)
            count, kind = work_count(res)
            settings = (
                f"{res.stats['substeps']} substeps ({DT / res.stats['substeps'] * 1e3:.3g} ms)"
                if res.stats["substeps"] is not None
                else f"reltol = abstol = {options.reltol:g}"
            )
            rows.append({
                "model": case.label,
                "model_file": str(case.model.params.source),
                "method": method,
                "settings": settings,
                "substeps": res.stats["substeps"],
                "reltol": options.reltol if res.stats["substeps"] is None else None,
                "t_final_s": case.t_final,
                "success": res.success,
                "wall_s_median": wall["median"],
                "wall_s_iqr": wall["iqr"],
                "wall_s_min": wall["min"],
                "wall_s_max": wall["max"],
                "loop_s_median": float(np.median(loops)),
                "real_time_factor": case.t_final / wall["median"],
                "final_pos_err_m": final_position_error(res, reference, case.model.n_mbc),
                "n_rhs_or_steps": count,
                "count_kind": kind,
                "reference_wall_s": ref_wall,
            })

    notes = [
        "wall: the whole `simulate()` call (median of the repeats); real-time factor = "
        f"simulated time / wall; final pos. err: largest final-position error of any MBC "
        f"against cvodes with reltol = abstol = {REFERENCE.reltol:g}.",
    ]
    meta = {
        "dt": DT,
        "t_final_s": t_final,
        "repeats": repeats,
        "quick": quick,
        "reference": {"method": "cvodes", "reltol": REFERENCE.reltol, "abstol": REFERENCE.abstol},
    }
    common.write_results(args.out, "simulate", rows, COLUMNS, "Simulation", meta, notes)
    return rows


if __name__ == "__main__":
    main()
