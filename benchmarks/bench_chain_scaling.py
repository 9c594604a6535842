"""Chain RHS cost versus the number of MBCs: smoothed model vs sign enumeration (issue 3 item 4).

For N = 1, 2, 4, 8, 16, 32 (``models/chs_3mbc.toml`` with ``n_mbc = N``) the train runs at
0.5 m/s through a gentle curve (every MBC turned a little more than the one ahead, a
consistent state with ``model.check_state(x) is None``), the tracks a few percent faster than
the ground. Measured, side by side in the same rounds:

- ``smooth``: ``f = model.dynamics()``, the cost per evaluation inside ``f.map(batch)``
  (``eval_us``, pure evaluation) and of one call ``f(x, u)`` from Python (``call_us``);
- ``exact``: :func:`chs_ocp.physics.chain.exact_accelerations` on ``model.exact()`` (enumeration of
  up to 2^(N-1) sign patterns of the dolly normal forces, one dense solve each), for N up to
  ``--exact-max`` (8); ``solves`` is the number of patterns it tried.

Targets: per-MBC cost at N = 32 within 2x of N = 4; at N = 8 the smooth model at least 50x
faster than the enumeration (one Python call of each).

Run ``python benchmarks/bench_chain_scaling.py`` (writes ``results/benchmarks/chain_scaling.*``
including ``chain_scaling.png``).
"""

from __future__ import annotations

import inspect
import math
import time
from pathlib import Path
from typing import Any

import casadi as ca
import common
import numpy as np

from chs_ocp import Model, load_model
from chs_ocp.physics.chain import exact_accelerations

MODEL_FILE = common.REPO_ROOT / "models" / "chs_3mbc.toml"
SIZES = (1, 2, 4, 8, 16, 32)
SPEED = 0.5
"""Forward speed of the train [m/s]."""
HEADING_STEP = 0.05
"""Heading change from one MBC to the next [rad] (a gentle curve)."""
SLIP = 0.03
"""Track speeds are ``(1 + SLIP)`` times the ground speeds of the tracks."""

COLUMNS = (
    common.Column("n_mbc", "N", "d"),
    common.Column("method", "method"),
    common.Column("eval_us", "eval [µs]", ".4g"),
    common.Column("eval_us_iqr", "IQR [µs]", ".3g"),
    common.Column("per_mbc_us", "per MBC [µs]", ".3g"),
    common.Column("call_us", "one call [µs]", ".4g"),
    common.Column("solves", "solves", "d"),
    common.Column("n_instructions", "SX instr.", "d"),
    common.Column("instructions_per_mbc", "instr./MBC", ".0f"),
    common.Column("build_s", "build [s]", ".3f"),
)


def enumerate_signs(system: ca.Function, n_mbc: int, x: np.ndarray, u: np.ndarray):
    """Call :func:`chs_ocp.physics.chain.exact_accelerations` with either of its signatures.

    ``exact_accelerations(system, n_mbc, x, u)`` (first version) or
    ``exact_accelerations(system, x, u)`` (the number of dollies taken from ``system``).
    """
    if len(inspect.signature(exact_accelerations).parameters) == 4:
        return exact_accelerations(system, n_mbc, x, u)
    return exact_accelerations(system, x, u)


def curved_state(model: Model, speed: float, heading_step: float) -> np.ndarray:
    """A train in a gentle curve: each MBC turned ``heading_step`` from the last.

    The pig of link ``j`` bisects the headings of MBC ``j`` and ``j+1``; every dolly sits in
    the middle of its travel; every MBC moves at ``speed`` with the yaw rate of a curve of the
    train's pitch ``e_r + L + e_D`` per ``heading_step``.

    Parameters
    ----------
    model : Model
        The chain model.
    speed : float
        Forward speed of every MBC [m/s].
    heading_step : float
        Heading change from MBC ``j`` to ``j+1`` [rad] (positive: the train turns left).

    Returns
    -------
    numpy.ndarray, shape (6N,)
    """
    p = model.params
    e_d = 0.5 * (p.dolly.travel_min + p.dolly.travel_max)
    pitch = p.mbcs[0].rear_pin_offset + p.pig.length + e_d
    omega = speed * heading_step / pitch

    def ahead(angle: float) -> np.ndarray:
        return np.array([math.cos(angle), math.sin(angle)])

    theta, centre, rows = 0.0, np.zeros(2), []
    for j in range(model.n_mbc):
        if j > 0:
            pin = centre - p.mbcs[j - 1].rear_pin_offset * ahead(theta)
            dolly = pin - p.pig.length * ahead(theta - 0.5 * heading_step)
            theta -= heading_step
            centre = dolly - e_d * ahead(theta)
        rows.append([centre[0], centre[1], theta, speed, 0.0, omega])
    return np.array(rows).ravel()


def track_speeds(model: Model, x: np.ndarray, slip: float) -> np.ndarray:
    """Track speeds ``(1 + slip)`` times the ground speeds ``v_x +- omega B/2`` of each track."""
    u = []
    for j, m in enumerate(model.params.mbcs):
        vx, omega = x[6 * j + 3], x[6 * j + 5]
        half = 0.5 * m.tread
        u += [(1.0 + slip) * (vx + omega * half), (1.0 + slip) * (vx - omega * half)]
    return np.array(u)


def build(n_mbc: int, with_exact: bool) -> dict[str, Any]:
    """Build the smooth (and exact) functions of the N-MBC chain, timing each build."""
    model = load_model(MODEL_FILE, overrides={"n_mbc": n_mbc})
    tic = time.perf_counter()
    f = model.dynamics()
    built = {"model": model, "f": f, "build_s": time.perf_counter() - tic}
    if with_exact:
        tic = time.perf_counter()
        built["system"] = model.exact().functions().system
        built["exact_build_s"] = time.perf_counter() - tic
    return built


def crossing_ratio(rows: list[dict[str, Any]], n_a: int, n_b: int) -> float | None:
    """``per_mbc_us(N = n_b) / per_mbc_us(N = n_a)`` of the smooth rows (None if missing)."""
    per = {r["n_mbc"]: r["per_mbc_us"] for r in rows if r["method"] == "smooth"}
    return per[n_b] / per[n_a] if n_a in per and n_b in per else None


def targets(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Verdicts of the two targets, and the DESIGN.md per-MBC ratio from N = 2 to N = 32."""
    out = []
    ratio = crossing_ratio(rows, 4, 32)
    out.append(common.verdict(
        "per-MBC cost at N = 32 within 2x of N = 4",
        None if ratio is None else ratio <= 2.0,
        "not measured" if ratio is None else f"ratio {ratio:.2f}",
    ))
    smooth = {r["n_mbc"]: r for r in rows if r["method"] == "smooth"}
    exact = {r["n_mbc"]: r for r in rows if r["method"] == "exact"}
    if 8 in smooth and 8 in exact:
        speedup = exact[8]["eval_us"] / smooth[8]["call_us"]
        pure = exact[8]["eval_us"] / smooth[8]["eval_us"]
        out.append(common.verdict(
            "at N = 8 the smooth model >= 50x faster than the enumeration",
            speedup >= 50.0,
            f"{speedup:.0f}x one call vs one call ({pure:.0f}x against the cost per "
            f"evaluation in a map); the enumeration took {exact[8]['solves']} solves",
        ))
    else:
        out.append(common.verdict(
            "at N = 8 the smooth model >= 50x faster than the enumeration", None, "not measured"
        ))
    ratio = crossing_ratio(rows, 2, 32)
    if ratio is not None:
        out.append(common.verdict(
            "(DESIGN.md) per-MBC cost roughly constant from N = 2 to N = 32", None,
            f"ratio N = 32 / N = 2: {ratio:.2f} (informational, no threshold)",
        ))
    return out


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Log-log evaluation time vs N and the per-MBC cost vs N, saved as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    series = [
        ("smooth", "eval_us", "smooth, per eval in map", "o-"),
        ("smooth", "call_us", "smooth, one Python call", "s--"),
        ("exact", "eval_us", "exact enumeration, one call", "^-"),
    ]
    for method, key, label, style in series:
        sel = [r for r in rows if r["method"] == method]
        if not sel:
            continue
        n = np.array([r["n_mbc"] for r in sel], dtype=float)
        t = np.array([r[key] for r in sel])
        left.loglog(n, t, style, label=label)
        right.semilogx(n, t / n, style, label=label)
    smooth = [r for r in rows if r["method"] == "smooth"]
    if smooth:
        n = np.array([r["n_mbc"] for r in smooth], dtype=float)
        last = smooth[-1]["eval_us"]
        left.loglog(n, last * n / n[-1], ":", color="grey", label="∝ N (through the largest N)")
    for ax in (left, right):
        ax.set_xlabel("number of MBCs N")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    left.set_ylabel("RHS evaluation time [µs]")
    right.set_ylabel("time per MBC [µs]")
    right.set_yscale("log")
    left.set_title("chain RHS cost")
    right.set_title("cost per MBC")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def measure_size(
    n_mbc: int, with_exact: bool, repeats: int, budget: float, batch: int
) -> list[dict[str, Any]]:
    """Rows of one N: the smooth model, and the enumeration if ``with_exact``.

    Parameters
    ----------
    n_mbc : int
        Number of MBCs.
    with_exact : bool
        Also time :func:`chs_ocp.physics.chain.exact_accelerations`.
    repeats : int
        Timing rounds (smooth and exact interleaved).
    budget : float
        Duration of one timing sample [s].
    batch : int
        Evaluations per call of the mapped smooth function.
    """
    rows: list[dict[str, Any]] = []
    b = build(n_mbc, with_exact)
    model, f = b["model"], b["f"]
    plant = curved_state(model, SPEED, HEADING_STEP)
    u = track_speeds(model, plant, SLIP)
    x = model.extend(plant, u)  # relaxed: the extra states at their fixed point
    reason = model.check_state(x)
    if reason is not None:
        raise RuntimeError(f"N = {n_mbc}: the benchmark state is impossible: {reason}")
    xd, ud = ca.DM(x), ca.DM(u)
    fmap = f.map(batch)
    xs, us = ca.repmat(xd, 1, batch), ca.repmat(ud, 1, batch)
    fns: dict[str, Any] = {"map": lambda: fmap(xs, us), "call": lambda: f(xd, ud)}
    solves = None
    if with_exact:
        system = b["system"]
        w, solves = enumerate_signs(system, n_mbc, plant, u)
        fns["exact"] = lambda: enumerate_signs(system, n_mbc, plant, u)
        smooth_acc = np.array(f(xd, ud)).ravel()
        exact_acc = np.concatenate([w[9 * j : 9 * j + 3] for j in range(n_mbc)])
        acc_diff = float(np.max(np.abs(
            np.concatenate([smooth_acc[6 * j + 3 : 6 * j + 6] for j in range(n_mbc)])
            - exact_acc
        )))
    stats = common.timed_interleaved(fns, repeats, budget, {"map": 1e6 / batch})
    n_instr = int(f.n_instructions())
    rows.append({
        "n_mbc": n_mbc,
        "method": "smooth",
        "eval_us": stats["map"]["median"],
        "eval_us_iqr": stats["map"]["iqr"],
        "per_mbc_us": stats["map"]["median"] / n_mbc,
        "call_us": stats["call"]["median"],
        "call_us_iqr": stats["call"]["iqr"],
        "build_s": b["build_s"],
        "n_instructions": n_instr,
        "instructions_per_mbc": n_instr / n_mbc,
        "map_batch": batch,
    })
    if with_exact:
        rows.append({
            "n_mbc": n_mbc,
            "method": "exact",
            "eval_us": stats["exact"]["median"],
            "eval_us_iqr": stats["exact"]["iqr"],
            "per_mbc_us": stats["exact"]["median"] / n_mbc,
            "call_us": stats["exact"]["median"],
            "solves": solves,
            "max_patterns": 2 ** (n_mbc - 1),
            "build_s": b["exact_build_s"],
            "n_instructions": int(system.n_instructions()),
            "instructions_per_mbc": system.n_instructions() / n_mbc,
            "max_abs_acc_diff_vs_smooth": acc_diff,
        })
    return rows


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``chain_scaling.{json,md,meta.json,png}``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``): ``--out``, ``--quick``,
        ``--repeats``, ``--sizes``, ``--exact-max``.

    Returns
    -------
    list of dict
        The rows written to ``chain_scaling.json``.
    """
    parser = common.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="values of N")
    parser.add_argument("--exact-max", type=int, default=None, help="largest N enumerated")
    args = parser.parse_args(argv)
    quick = args.quick
    sizes = args.sizes or ([1, 2] if quick else list(SIZES))
    exact_max = args.exact_max if args.exact_max is not None else (2 if quick else 8)
    repeats = args.repeats or (2 if quick else 9)
    budget = 0.005 if quick else 0.15
    batch = 4 if quick else 200

    rows: list[dict[str, Any]] = []
    for n_mbc in sizes:
        rows += measure_size(n_mbc, n_mbc <= exact_max, repeats, budget, batch)

    verdicts = targets(rows)
    notes = [
        f"smooth eval: cost per evaluation inside `f.map({batch})`; one call: `f(x, u)` from "
        "Python with DM inputs; exact: one call of `exact_accelerations` (its SX instr. are "
        "those of the `system` function evaluated once per solve); per MBC = eval / N. "
        f"State: {SPEED} m/s through a curve of {HEADING_STEP} rad per MBC, track slip "
        f"{SLIP:.0%}.",
        "",
        *common.verdict_lines(verdicts),
    ]
    meta = {
        "model_file": str(MODEL_FILE.relative_to(common.REPO_ROOT)),
        "sizes": sizes,
        "exact_max": exact_max,
        "repeats": repeats,
        "sample_budget_s": budget,
        "map_batch": batch,
        "quick": quick,
        "state": {"speed": SPEED, "heading_step_rad": HEADING_STEP, "slip": SLIP},
        "targets": verdicts,
    }
    paths = common.write_results(
        args.out, "chain_scaling", rows, COLUMNS, "Chain scaling", meta, notes
    )
    plot(rows, paths["json"].with_suffix(".png"))
    return rows


if __name__ == "__main__":
    main()
