"""RHS cost and accuracy of the traction-integral choices of the one-MBC model (issue 2 item 8).

Variants: ``traction="closed_form"`` and ``traction="gauss"`` with 8, 16 and 32 nodes, each as
CasADi's SX virtual machine, and (if a C compiler is present) the closed form and 16-node Gauss
compiled with CasADi code generation + ``-O2`` and loaded with ``casadi.external``.

Per variant: the time of one call ``f(x, u)`` from Python with DM inputs (call overhead
included), the cost per evaluation inside ``f.map(1000)`` (pure evaluation), the time of one
call of the Jacobian ``f.jacobian()``, and the largest relative error of the right tractive
effort ``F_R_1`` (``model.outputs()``) over a grid of slips against an independent reference:
adaptive quadrature (``scipy.integrate.quad``) of eq. 4.16 with the pressure of eqs. 4.5-4.11
and the model's regularized slip ``|V_t - V| / sqrt(V_t^2 + eps^2)`` (README, errata).

Run ``python benchmarks/bench_rhs.py`` (writes ``results/benchmarks/rhs.{json,md,meta.json}``).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca
import common
import numpy as np
from scipy.integrate import quad

from chs_ocp import Model, load_model

MODEL_FILE = common.REPO_ROOT / "models" / "mbc_coal_dust.toml"
GAUSS_NODES = (8, 16, 32)
COMPILED = ("closed_form", "gauss16")
"""Variants that are also benchmarked compiled."""

COLUMNS = (
    common.Column("variant", "variant"),
    common.Column("n_instructions", "SX instr.", "d"),
    common.Column("eval_us_median", "call [µs]", ".2f"),
    common.Column("eval_us_iqr", "call IQR [µs]", ".2f"),
    common.Column("map_us_median", "in map [µs/eval]", ".3f"),
    common.Column("jac_us_median", "Jacobian call [µs]", ".2f"),
    common.Column("speedup_map", "speed-up vs closed form (map)", ".2f"),
    common.Column("max_rel_err", "max rel. err F_R", ".2e"),
)


def variants(model: Model, nodes: tuple[int, ...]) -> dict[str, Model]:
    """The interpreted variants: closed form, then Gauss with each node count."""
    out = {"closed_form": model.with_options(traction="closed_form")}
    for n in nodes:
        out[f"gauss{n}"] = model.with_options(traction="gauss", gauss_nodes=n)
    return out


def typical_point(model: Model) -> tuple[ca.DM, ca.DM]:
    """A typical operating point: 0.5 m/s, a gentle turn, a few percent of slip."""
    x = model.initial_state(speed=0.5)
    x[4], x[5] = 0.002, 0.02
    return ca.DM(x), ca.DM([0.53, 0.50])


def slip_grid(model: Model, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States and inputs (columns) of a slip grid: ground speed 0.5 m/s, slip -1 .. 0.95.

    Returns
    -------
    x : (nx, n), u : (2, n), slips : (n,)
        Zero slip is left out (the relative error is undefined where the force vanishes).
        The relaxed formulation's slip states are at their fixed point for each column's
        track speeds (``Model.extend``): the steady slip of eq. 4.14.
    """
    slips = np.linspace(-1.0, 0.95, n)
    slips = slips[np.abs(slips) > 1e-3]
    speed = 0.5
    vt = speed / (1.0 - slips)
    plant = model.initial_state(speed=speed)[: model.n_plant]
    x = np.column_stack([model.extend(plant, [v, v]) for v in vt])
    return x, np.vstack([vt, vt]), slips


def tractive_effort_on_grid(model: Model, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``F_R_1`` of ``model.outputs()`` at every column of ``(x, u)``."""
    h = model.outputs()
    return np.asarray(h.map(x.shape[1])(x=x, u=u)["F_R_1"]).ravel()


def quadrature_effort(model: Model, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``F_R_1`` by adaptive quadrature of eq. 4.16, independent of ``chs_ocp.physics.terrain``.

    One MBC without pin loads: the right track's pressure is ``p(x)/(2 w) + P_R/(l w)`` with
    ``P_f, P_r`` of eqs. 4.5-4.6 and ``P_R = -W e_y / B`` (4.8); the shear displacement is
    ``j = |i| (l/2 - sign(V_t) x)`` (4.15) with the model's regularized slip.
    """
    mbc, terrain = model.params.mbcs[0], model.params.terrain
    length, width, eps = mbc.track_length, mbc.track_width, model.params.smoothing.velocity
    weight = mbc.mass * 9.80665
    p_front = weight / length + 6.0 / length**2 * weight * mbc.cg_offset_x
    p_rear = weight / length - 6.0 / length**2 * weight * mbc.cg_offset_x
    couple = -weight * mbc.cg_offset_y / mbc.tread
    tan_phi = math.tan(math.radians(terrain.friction_angle_deg))
    out = []
    for column in range(x.shape[1]):
        vx, omega = x[3, column], x[5, column]
        vt, v = u[0, column], vx + 0.5 * mbc.tread * omega
        slip = abs(vt - v) / math.hypot(vt, eps)
        direction = math.copysign(1.0, vt)

        def integrand(s: float, slip=slip, direction=direction) -> float:
            line = (p_front - p_rear) / length * s + 0.5 * (p_front + p_rear)  # 4.2
            sigma = line / (2.0 * width) + couple / (length * width)  # 4.10
            j = slip * (0.5 * length - direction * s)
            return (terrain.cohesion + sigma * tan_phi) * -math.expm1(-j / terrain.shear_modulus)

        integral = quad(integrand, -0.5 * length, 0.5 * length, epsabs=0.0, epsrel=1e-13)[0]
        out.append(math.copysign(width * integral, vt - v))
    return np.array(out)


def timing_closures(
    name: str, f: ca.Function, jac: ca.Function, point: tuple[ca.DM, ca.DM], batch: int
) -> tuple[dict[str, Any], dict[str, float]]:
    """Callables to time for one variant (single call, map of ``batch``, Jacobian call).

    Returns
    -------
    fns : dict
        ``"<name>/call"``, ``"<name>/map"``, ``"<name>/jac"`` -> callable without arguments.
    scales : dict
        Unit of each: microseconds per call, per evaluation for the map.
    """
    x, u = point
    xdot = f(x, u)
    fmap = f.map(batch)
    xs, us = ca.repmat(x, 1, batch), ca.repmat(u, 1, batch)
    fns = {
        f"{name}/call": lambda: f(x, u),
        f"{name}/map": lambda: fmap(xs, us),
        f"{name}/jac": lambda: jac(x, u, xdot),
    }
    return fns, {f"{name}/map": 1e6 / batch}


def timing_columns(name: str, stats: dict[str, dict], batch: int) -> dict[str, Any]:
    """Row entries of one variant from the results of :func:`common.timed_interleaved`."""
    call, mapped, jacobian = (stats[f"{name}/{kind}"] for kind in ("call", "map", "jac"))
    return {
        "eval_us_median": call["median"],
        "eval_us_iqr": call["iqr"],
        "map_us_median": mapped["median"],
        "map_us_iqr": mapped["iqr"],
        "jac_us_median": jacobian["median"],
        "jac_us_iqr": jacobian["iqr"],
        "calls_per_sample": call["calls"],
        "map_batch": batch,
    }


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``rhs.json``, ``rhs.md`` and ``rhs.meta.json``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``): ``--out``, ``--quick``,
        ``--repeats``, ``--no-compile``.

    Returns
    -------
    list of dict
        The rows written to ``rhs.json``.
    """
    parser = common.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--no-compile", action="store_true", help="skip the compiled variants")
    args = parser.parse_args(argv)
    quick = args.quick
    repeats = args.repeats or (3 if quick else 11)
    budget = 0.005 if quick else 0.1
    batch = 10 if quick else 1000
    nodes = (8,) if quick else GAUSS_NODES

    base = load_model(MODEL_FILE)
    models = variants(base, nodes)
    point = typical_point(base)
    grid_x, grid_u, slips = slip_grid(base, 21 if quick else 400)
    reference = quadrature_effort(base, grid_x, grid_u)

    rows: list[dict[str, Any]] = []
    fns: dict[str, Any] = {}
    scales: dict[str, float] = {}
    functions: dict[str, tuple[ca.Function, ca.Function]] = {}
    for name, model in models.items():
        f = model.dynamics()
        jac = f.jacobian()
        functions[name] = (f, jac)
        effort = tractive_effort_on_grid(model, grid_x, grid_u)
        rel = np.abs(effort - reference) / np.abs(reference)
        rows.append({
            "variant": name,
            "traction": model.options.traction,
            "gauss_nodes": model.options.gauss_nodes if model.options.traction == "gauss" else None,
            "compiled": False,
            "n_instructions": int(f.n_instructions()),
            "max_rel_err": float(rel.max()),
            "worst_slip": float(slips[int(np.argmax(rel))]),
        })
        more, more_scales = timing_closures(name, f, jac, point, batch)
        fns.update(more)
        scales.update(more_scales)

    skipped = None
    if args.no_compile:
        skipped = "--no-compile"
    elif common.c_compiler() is None:
        skipped = "no C compiler found"
    with tempfile.TemporaryDirectory(prefix="chs_bench_rhs") as tmp:
        for name in [] if skipped else [n for n in COMPILED if n in functions]:
            f, jac = functions[name]
            built = common.compile_functions([f, jac], f"rhs_{name}", Path(tmp) / name)
            assert built is not None  # a compiler was found above
            ext, compile_s = built
            interpreted = next(r for r in rows if r["variant"] == name)
            label = f"{name} (compiled -O2)"
            rows.append({
                **interpreted,
                "variant": label,
                "compiled": True,
                "compile_s": compile_s,
                "max_abs_diff_vs_interpreted": float(
                    np.max(np.abs(np.array(ext[f.name()](*point) - f(*point))))
                ),
            })
            more, more_scales = timing_closures(label, ext[f.name()], ext[jac.name()], point, batch)
            fns.update(more)
            scales.update(more_scales)
        stats = common.timed_interleaved(fns, repeats, budget, scales)
    for row in rows:
        row.update(timing_columns(row["variant"], stats, batch))

    ref_map = rows[0]["map_us_median"]
    for row in rows:
        row["speedup_map"] = ref_map / row["map_us_median"]

    notes = [
        "call: one `f(x, u)` from Python with DM inputs (includes the Python/CasADi call "
        f"overhead); in map: cost per evaluation inside `f.map({batch})`; Jacobian call: one call "
        "of `f.jacobian()`; max rel. err F_R: largest relative error of `F_R_1` against the "
        f"closed form over {slips.size} slips in [-1, 0.95] at 0.5 m/s.",
    ]
    if skipped:
        notes.append(f"Compiled variants skipped: {skipped}.")
    meta = {
        "model_file": str(MODEL_FILE.relative_to(common.REPO_ROOT)),
        "repeats": repeats,
        "sample_budget_s": budget,
        "map_batch": batch,
        "quick": quick,
        "compiled_skipped": skipped,
        "state": np.asarray(point[0]).ravel(),
        "input": np.asarray(point[1]).ravel(),
    }
    common.write_results(args.out, "rhs", rows, COLUMNS, "RHS of the one-MBC model", meta, notes)
    return rows


if __name__ == "__main__":
    main()
