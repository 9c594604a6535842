"""Solve time and iterations of the trajectory-optimization problems (issue 4 item 5).

Every problem scenario of ``problems/`` with ``run = "ocp"`` (``straight_run``,
``mbc_turn_min_time``) is solved with direct collocation and with multiple shooting (RK4;
warm-started from the collocation solution, which it needs on this stiff model), by IPOPT and
by fatrop. A solver that cannot take the problem is a row with its status, not a crash.

Run ``python benchmarks/bench_ocp.py`` (writes ``results/benchmarks/ocp.{json,md,meta.json}``).
"""

from __future__ import annotations

from typing import Any

import common

from chs_ocp.ocp import Guess, SolverOptions, solve
from chs_ocp.ocp_scenario import build_problem, ocp_spec
from chs_ocp.scenario import load_scenario
from chs_ocp.transcription import DirectCollocation, MultipleShooting

PROBLEMS = ("straight_run", "mbc_turn_min_time")
COLUMNS = (
    common.Column("problem", "problem"),
    common.Column("transcription", "transcription"),
    common.Column("solver", "solver"),
    common.Column("success", "success"),
    common.Column("final_time_s", "final time [s]", ".3f"),
    common.Column("iterations", "iterations", "d"),
    common.Column("solve_s", "solve [s]", ".2f"),
    common.Column("status", "status"),
)


def run_problem(name: str, solvers: tuple[str, ...], shooting: bool) -> list[dict[str, Any]]:
    """Rows of one problem: collocation, then (``shooting``) multiple shooting from it."""
    scenario = load_scenario(common.REPO_ROOT / "problems" / f"{name}.toml")
    spec = ocp_spec(scenario)
    model = scenario.load_model()
    problem, guess = build_problem(scenario, model, spec)
    rows = []
    for solver in solvers:
        col = solve(problem, DirectCollocation(intervals=spec.intervals),
                    SolverOptions(solver=solver), guess)
        methods = [("collocation", col)]
        if col.success and shooting:
            ms = solve(problem, MultipleShooting(intervals=spec.intervals, substeps=80),
                       SolverOptions(solver=solver), Guess.from_result(col))
            methods.append(("multiple shooting (RK4, 80 substeps)", ms))
        for label, res in methods:
            rows.append({
                "problem": name, "transcription": label, "solver": solver,
                "success": res.success, "final_time_s": res.metrics["final_time_s"],
                "iterations": res.stats["iterations"], "solve_s": res.stats["solve_time_s"],
                "status": res.stats["return_status"],
            })
    return rows


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``ocp.json``, ``ocp.md`` and ``ocp.meta.json``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``): ``--out``, ``--quick`` (a smoke
        test: the straight run by collocation with IPOPT only).
    """
    args = common.base_parser(__doc__.splitlines()[0]).parse_args(argv)
    problems = PROBLEMS[:1] if args.quick else PROBLEMS
    solvers = ("ipopt",) if args.quick else ("ipopt", "fatrop")
    rows = [row for name in problems for row in run_problem(name, solvers, not args.quick)]
    notes = ["Multiple shooting is warm-started from the collocation solution; fatrop needs a "
             "stage-wise variable layout that `chs_ocp.ocp` does not build yet."]
    common.write_results(args.out, "ocp", rows, COLUMNS, "Trajectory optimization",
                         {"quick": args.quick, "problems": list(problems),
                          "solvers": list(solvers)}, notes)
    return rows


if __name__ == "__main__":
    main()
