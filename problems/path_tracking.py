"""Three-MBC train: path tracking at a prescribed speed (path_tracking.toml).

Runs headless: ``chs-ocp run problems/path_tracking.toml`` with the same options::

    python problems/path_tracking.py [--out DIR] [--set KEY=VALUE ...] [--quiet]
"""

from pathlib import Path

from chs_ocp.cli import main_for_scenario

if __name__ == "__main__":
    raise SystemExit(main_for_scenario(Path(__file__).with_suffix(".toml")))
