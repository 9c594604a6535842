"""Three-MBC train: minimum-time 90 deg turn into a crosscut (crosscut_turn_min_time_10m.toml).

Runs headless: ``chs-ocp run problems/crosscut_turn_min_time_10m.toml`` with the same options::

    python problems/crosscut_turn_min_time_10m.py [--out DIR] [--set KEY=VALUE ...] [--quiet]
"""

from pathlib import Path

from chs_ocp.cli import main_for_scenario

if __name__ == "__main__":
    raise SystemExit(main_for_scenario(Path(__file__).with_suffix(".toml")))
