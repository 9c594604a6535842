"""Solve time and iterations of the trajectory-optimization problems (issue 4 item 5).

The minimum-time problem scenarios of ``problems/`` (``straight_run``, ``mbc_turn_min_time``,
``crosscut_turn_min_time_10m``) are solved with the scenario's direct collocation (on the
scenario's optimizer model, ``[ocp] optimizer_overrides``) and, for the one-MBC problems, with
multiple shooting (RK4; warm-started from the collocation solution, which it needs on this
stiff model), by IPOPT and by fatrop. A solver that cannot take the problem is a row with its
status, not a crash. ``fatrop / IPOPT`` is the ratio of the solve times where both succeed.

Run ``python benchmarks/bench_ocp.py`` (writes ``results/benchmarks/ocp.{json,md,meta.json}``).
"""

from __future__ import annotations

import json
from typing import Any

import common

from chs_ocp.ocp.problem import Guess, SolverOptions, solve
from chs_ocp.ocp.transcription import MultipleShooting
from chs_ocp.runs.ocp_problem import build_problem, ocp_spec, optimizer_model
from chs_ocp.runs.scenario import load_scenario

PROBLEMS = ("straight_run", "mbc_turn_min_time", "crosscut_turn_min_time_10m")
SHOOTING = ("straight_run", "mbc_turn_min_time")
"""Problems also solved by multiple shooting (RK4, warm-started from the collocation solution).
"""
COLUMNS = (
    common.Column("problem", "problem"),
    common.Column("transcription", "transcription"),
    common.Column("solver", "solver"),
    common.Column("success", "success"),
    common.Column("final_time_s", "final time [s]", ".3f"),
    common.Column("iterations", "iterations", "d"),
    common.Column("solve_s", "solve [s]", ".2f"),
    common.Column("fatrop_ratio", "fatrop / IPOPT", ".2f"),
    common.Column("status", "status"),
)


def run_problem(name: str, solvers: tuple[str, ...], shooting: bool) -> list[dict[str, Any]]:
    """Rows of one problem: collocation, then (``shooting``) multiple shooting from it."""
    scenario = load_scenario(common.REPO_ROOT / "problems" / f"{name}.toml")
    spec = ocp_spec(scenario)
    problem, guess = build_problem(scenario, optimizer_model(scenario, spec), spec)
    rows = []
    for solver in solvers:
        col = solve(problem, spec.transcription_method(),
                    SolverOptions(solver=solver, max_iter=spec.max_iter, tol=spec.tol,
                                  hessian=spec.hessian), guess)
        label = "collocation" + (" (DAE form)" if spec.implicit else "")
        methods = [(label, col)]
        if col.success and shooting:
            ms = solve(problem, MultipleShooting(intervals=spec.intervals, substeps=80),
                       SolverOptions(solver=solver), Guess.from_result(col))
            methods.append(("multiple shooting (RK4, 80 substeps)", ms))
        for label, res in methods:
            rows.append({
                "problem": name, "transcription": label, "solver": solver,
                "success": res.success, "final_time_s": res.metrics["final_time_s"],
                "iterations": res.stats["iterations"], "solve_s": res.stats["solve_time_s"],
                "fatrop_ratio": None, "status": res.stats["return_status"],
            })
    ipopt = {(r["problem"], r["transcription"]): r for r in rows
             if r["solver"] == "ipopt" and r["success"]}
    for row in rows:
        reference = ipopt.get((row["problem"], row["transcription"]))
        if row["solver"] == "fatrop" and row["success"] and reference is not None:
            row["fatrop_ratio"] = row["solve_s"] / reference["solve_s"]
    return rows


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``ocp.json``, ``ocp.md`` and ``ocp.meta.json``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``): ``--out``, ``--quick`` (a smoke
        test: the straight run by collocation with IPOPT only), ``--problems NAME ...`` (re-run
        only these: their rows replace theirs in an existing ``ocp.json``, the others are
        kept, and the notes say which were re-run).
    """
    parser = common.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--problems", nargs="+", choices=PROBLEMS, default=None,
                        help="re-run only these problems, keeping the other rows")
    args = parser.parse_args(argv)
    problems = PROBLEMS[:1] if args.quick else tuple(args.problems or PROBLEMS)
    solvers = ("ipopt",) if args.quick else ("ipopt", "fatrop")
    rows = [row for name in problems
            for row in run_problem(name, solvers, not args.quick and name in SHOOTING)]
    kept = []
    if args.problems and (args.out / "ocp.json").is_file():
        kept = [r for r in json.loads((args.out / "ocp.json").read_text())
                if r["problem"] not in problems]
    rows = sorted(kept + rows, key=lambda r: PROBLEMS.index(r["problem"]))
    notes = ["Multiple shooting is warm-started from the collocation solution; fatrop needs a "
             "stage-wise variable layout that `chs_ocp.ocp.problem` does not build yet, so it has "
             "no "
             "ratio to IPOPT here.",
             "crosscut_turn_min_time_10m: 3-MBC train, 10 m openings, collocation of the chain's "
             "free-body equations (DAE form) of the model file's model, the dollies' Coulomb "
             "law as complementarity constraints; "
             "target <= 30 s with IPOPT on 2 cores (solve: IPOPT alone; the warm start and the "
             "re-simulations come on top)."]
    if kept:
        notes.append(f"Re-run in this run: {', '.join(problems)}; the other rows are from the "
                     "previous run.")
    common.write_results(args.out, "ocp", rows, COLUMNS, "Trajectory optimization",
                         {"quick": args.quick, "problems": list(problems),
                          "solvers": list(solvers)}, notes)
    return rows


if __name__ == "__main__":
    main()
