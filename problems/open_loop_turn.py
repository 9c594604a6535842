"""Three-MBC train: open-loop turn, the followers delayed (open_loop_turn.toml).

Runs headless: ``chs-ocp run problems/open_loop_turn.toml`` with the same options. Writes
result.npz, summary.json, the figures and animation.gif into results/open_loop_turn/
(or --out DIR)::

    python problems/open_loop_turn.py [--out DIR] [--t-final T] [--set KEY=VALUE ...] [--quiet]
"""

from pathlib import Path

from chs_ocp.cli import main_for_scenario

if __name__ == "__main__":
    raise SystemExit(main_for_scenario(Path(__file__).with_suffix(".toml")))
