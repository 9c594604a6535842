"""Three-MBC train: open-loop turn, the followers delayed (open_loop_turn.toml).

Runs headless and writes result.npz, summary.json, the figures and animation.gif::

    python problems/open_loop_turn.py [--out DIR] [--t-final T]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from chs_ocp.plots import ANIMATION_FILE, animate_result, plot_result
from chs_ocp.scenario import load_scenario, run_simulation

SCENARIO = Path(__file__).with_suffix(".toml")


def main(argv: list[str] | None = None) -> int:
    """Simulate the scenario, write its files; exit code 0 on success, 1 if it stopped early."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results") / SCENARIO.stem)
    parser.add_argument("--t-final", type=float, help="simulate only the first T seconds")
    args = parser.parse_args(argv)
    sets = {} if args.t_final is None else {"simulate.t_final": args.t_final}

    scenario = load_scenario(SCENARIO, sets)
    model = scenario.load_model()
    result = run_simulation(scenario, model)
    result.save(args.out)
    plot_result(result, model, args.out)
    animate_result(result, model, args.out / ANIMATION_FILE)

    headings = ", ".join(f"{h:.1f}" for h in result.metrics["final_theta_deg"])
    print(f"t = {result.t[-1]:.1f} s: headings {headings} deg; dolly margin to the travel "
          f"limits >= {result.metrics['min_dolly_margin_m']:.2f} m; files in {args.out}")
    if not result.success:
        print(f"stopped early: {result.message}")
    return 0 if result.success else 1


if __name__ == "__main__":
    raise SystemExit(main())
