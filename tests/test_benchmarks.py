"""Smoke tests of the benchmark scripts: a tiny ``--quick`` run of each writes its files.

No timing is asserted (machines are noisy); only that the JSON rows and the markdown table
are written with the documented schema.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.fixture
def bench(monkeypatch):
    """Loader of ``benchmarks/<name>.py`` from its path, with its sibling ``common`` loaded.

    Modules are registered in ``sys.modules`` (undone after the test), as the dataclasses of
    the scripts need.
    """

    def load(name: str) -> ModuleType:
        spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, name, module)
        spec.loader.exec_module(module)
        return module

    load("common")
    return load


def check_outputs(out: Path, stem: str, required: set[str]) -> list[dict]:
    """The JSON list of rows has the required keys; meta and markdown exist."""
    rows = json.loads((out / f"{stem}.json").read_text())
    assert isinstance(rows, list) and rows
    for row in rows:
        assert required <= set(row), required - set(row)
    meta = json.loads((out / f"{stem}.meta.json").read_text())
    assert meta["benchmark"] == stem and meta["quick"] is True
    assert {"python", "casadi", "numpy", "chs_ocp", "cpu"} <= set(meta["machine"])
    md = (out / f"{stem}.md").read_text()
    assert md.startswith("## ") and "| --- |" in md
    assert md.count("\n| ") >= len(rows) + 1  # header and one line per row
    return rows


def test_common_statistics_and_table(bench):
    common = sys.modules["common"]
    stats = common.summarize([1.0, 2.0, 3.0, 4.0, 100.0], scale=2.0)
    assert stats["median"] == 6.0 and stats["min"] == 2.0 and stats["max"] == 200.0
    assert stats["iqr"] == pytest.approx(4.0) and stats["n"] == 5
    table = common.markdown_table(
        [{"a": 1.23456, "b": None}, {"a": float("nan"), "b": "x"}],
        [common.Column("a", "A", ".2f"), common.Column("b", "B")],
    )
    assert table.splitlines() == ["| A | B |", "| --- | --- |", "| 1.23 | — |", "| — | x |"]
    timings = common.timed_interleaved({"f": lambda: None, "g": lambda: None}, 2, 1e-4)
    assert set(timings) == {"f", "g"} and timings["f"]["n"] == 2


def test_bench_rhs_quick(bench, tmp_path):
    rows = bench("bench_rhs").main(["--quick", "--out", str(tmp_path)])
    check_outputs(
        tmp_path, "rhs",
        {"variant", "eval_us_median", "eval_us_iqr", "jac_us_median", "max_rel_err"},
    )
    by_variant = {r["variant"]: r for r in rows}
    # against adaptive quadrature of eq. 4.16 (1e-13): the closed form is exact to round-off
    # (the design's 1e-6 target), 8-node Gauss is not
    assert by_variant["closed_form"]["max_rel_err"] < 1e-9
    assert 1e3 * by_variant["closed_form"]["max_rel_err"] < by_variant["gauss8"]["max_rel_err"]
    assert by_variant["gauss8"]["max_rel_err"] < 0.1
    compiled = [r for r in rows if r["compiled"]]
    if sys.modules["common"].c_compiler() is not None:
        assert compiled and compiled[0]["max_abs_diff_vs_interpreted"] < 1e-9


def test_bench_rhs_without_compiler(bench, tmp_path):
    rows = bench("bench_rhs").main(["--quick", "--no-compile", "--out", str(tmp_path)])
    assert not any(r["compiled"] for r in rows)
    assert "Compiled variants skipped" in (tmp_path / "rhs.md").read_text()


def test_bench_simulate_quick(bench, tmp_path):
    rows = bench("bench_simulate").main(["--quick", "--out", str(tmp_path)])
    check_outputs(
        tmp_path, "simulate",
        {"model", "method", "wall_s_median", "real_time_factor", "final_pos_err_m",
         "n_rhs_or_steps"},
    )
    assert {(r["model"], r["method"]) for r in rows} >= {
        ("1 MBC", m) for m in ("cvodes", "idas", "rk4", "collocation")
    } | {("3-MBC train", "cvodes"), ("3-MBC train", "rk4")}
    assert all(r["success"] and r["final_pos_err_m"] < 0.1 for r in rows)


def test_bench_chain_scaling_quick(bench, tmp_path):
    rows = bench("bench_chain_scaling").main(["--quick", "--out", str(tmp_path)])
    check_outputs(tmp_path, "chain_scaling", {"n_mbc", "method", "eval_us"})
    assert {(r["n_mbc"], r["method"]) for r in rows} == {
        (1, "smooth"), (1, "exact"), (2, "smooth"), (2, "exact")
    }
    for row in rows:
        assert row["method"] in ("smooth", "exact") and row["eval_us"] > 0
    assert all(r["solves"] >= 1 for r in rows if r["method"] == "exact")
    png = (tmp_path / "chain_scaling.png").read_bytes()
    assert png.startswith(b"\x89PNG")
    meta = json.loads((tmp_path / "chain_scaling.meta.json").read_text())
    assert [t["passed"] for t in meta["targets"]][:2] == [None, None]  # N = 4, 8, 32 not run


def test_curved_state_is_possible_and_turning(bench):
    mod = bench("bench_chain_scaling")
    from chs_ocp import load_model

    model = load_model(mod.MODEL_FILE, overrides={"n_mbc": 4})
    plant = mod.curved_state(model, 0.5, 0.05)  # 6N
    x = model.extend(plant, mod.track_speeds(model, plant, mod.SLIP))
    assert model.check_state(x) is None
    assert plant[2::6] == pytest.approx([0.0, -0.05, -0.10, -0.15])
    e_d = [float(v) for v in model.functions().reach(x)[1].full().ravel()]
    mid = 0.5 * (model.params.dolly.travel_min + model.params.dolly.travel_max)
    assert e_d == pytest.approx([mid] * 3)


def test_bench_ocp_quick(bench, tmp_path):
    rows = bench("bench_ocp").main(["--quick", "--out", str(tmp_path)])
    check_outputs(tmp_path, "ocp", {"problem", "transcription", "solver", "success",
                                    "final_time_s", "iterations", "solve_s"})
    assert [r["success"] for r in rows] == [True]
    assert rows[0]["final_time_s"] > 20.0  # at least distance / speed limit


def test_bench_mpc_quick(bench, tmp_path):
    rows = bench("bench_mpc").main(["--quick", "--out", str(tmp_path)])
    check_outputs(tmp_path, "mpc", {"controller", "compile", "plant", "min_clearance_m",
                                    "median_ms", "p95_ms", "max_ms", "fallbacks"})
    assert [r["controller"] for r in rows] == ["centralized", "centralized RTI"]
    assert all(r["fallbacks"] == 0 and r["min_clearance_m"] > 0.0 for r in rows)


def test_bench_codegen_quick(bench, tmp_path):
    mod = bench("bench_codegen")
    if mod.codegen.find_compiler() is None:
        pytest.skip("no C compiler: bench_codegen has nothing to measure")
    rows = mod.main(["--quick", "--out", str(tmp_path)])
    check_outputs(tmp_path, "codegen", {"case", "vm", "compiled", "speedup"})
    assert [r["case"].split()[0] for r in rows] == ["dynamics", "Jacobian", "simulate",
                                                     "simulate"]
    assert all(r["vm"] > 0 and r["compiled"] > 0 and r["speedup"] > 0 for r in rows)
    assert all(r["max_diff"] < 1e-9 for r in rows)  # the compiled code gives the VM's values


def test_bench_formulation_quick(bench, tmp_path):
    rows = bench("bench_formulation").main(["--quick", "--out", str(tmp_path)])
    check_outputs(tmp_path, "formulation", {"section", "formulation"})
    sections = {s: [r for r in rows if r["section"] == s] for s in ("spectrum", "turn", "scaling")}
    assert len(rows) == sum(map(len, sections.values()))
    states = {r["state"] for r in sections["spectrum"]}
    limits = {(r["state"], r["formulation"]): r["rk4_limit_ms"] for r in sections["spectrum"]}
    assert len(states) == 4 and set(limits) == {(s, f) for s in states
                                                for f in ("seed", "relaxed")}
    # the stiff modes of the seed's smoothed contacts are gone in every state
    assert all(limits[s, "relaxed"] > 20.0 > 2.0 > limits[s, "seed"] for s in states)
    turn = sections["turn"]
    assert {(r["formulation"], r["code"], r["method"]) for r in turn} == {
        (f, c, m) for f in ("seed", "relaxed") for c in ("compiled", "VM")
        for m in ("cvodes", "rk4")}
    assert all(r["completed"] and r["real_time_factor"] > 0 for r in turn)
    # one input schedule: the two codes give the same answer
    errors = {(r["formulation"], r["code"], r["settings"], r["dt"]): r["final_pos_err_m"]
              for r in turn}
    for (name, _, settings, dt), err in errors.items():
        assert err == pytest.approx(errors[name, "VM", settings, dt], rel=1e-3, abs=1e-9)
    assert {(r["n_mbc"], r["formulation"]) for r in sections["scaling"]} == {
        (n, f) for n in (1, 2) for f in ("seed", "relaxed")}
    md = (tmp_path / "formulation.md").read_text()
    assert "### Spectra" in md and "### Per-MBC cost" in md and "**PASS**" in md


@pytest.mark.slow
def test_bench_sweep_quick(bench, tmp_path):
    """Four cases on 1 and 2 local workers, a separate scheduler + 2 workers, and one by one
    (about 2 minutes: three clusters and 16 runs of chs-ocp)."""
    rows = bench("bench_sweep").main(["--quick", "--out", str(tmp_path)])
    assert [r["engine"] for r in rows] == ["one by one, one process", "Dask, local cluster",
                                           "Dask, local cluster",
                                           "Dask, separate scheduler + 2 workers"]
    assert all(r["cases"] == 4 and r["wall_s"] > 0 for r in rows)
    check_outputs(tmp_path, "sweep", {"wall_s", "speedup_vs_loop", "overhead_per_case_s"})


@pytest.mark.slow
def test_bench_estimate_quick(bench, tmp_path):
    """Four noisy seeds through chs-ocp estimate (RK4 shooting and collocation) and scipy's
    least_squares side by side."""
    rows = bench("bench_estimate").main(["--quick", "--out", str(tmp_path)])
    assert [r["method"].split(" (")[0] for r in rows] == ["chs-ocp estimate",
                                                          "chs-ocp estimate",
                                                          "scipy least_squares"]
    assert all(r["cases"] == 4 and 0 <= r["converged"] <= 4 and r["median_s"] > 0
               for r in rows)
    assert rows[0]["converged"] == 4 and rows[1]["converged"] == 4
    check_outputs(tmp_path, "estimate", {"coverage_mu_y", "z_rms", "median_s"})
