"""The main job's easy case: NMPC along the centreline of a 10 m panel (crosscut_turn_10m.toml).

Runs headless: ``chs-ocp run problems/crosscut_turn_10m.toml`` with the same options. Writes
result.npz, summary.json, the figures and animation.gif into results/crosscut_turn_10m/ (or
--out DIR)::

    python problems/crosscut_turn_10m.py [--out DIR] [--set KEY=VALUE ...] [--quiet]

e.g. ``--set model.terrain.mu_y=0.35`` runs the plant on a floor 30% less resistant
laterally than the controller believes; ``--set mpc.structure=decentralized``, ``--set
mpc.rti=true`` switch the controller.
"""

from pathlib import Path

from chs_ocp.cli import main_for_scenario

if __name__ == "__main__":
    raise SystemExit(main_for_scenario(Path(__file__).with_suffix(".toml")))
