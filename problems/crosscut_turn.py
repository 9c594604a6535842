"""The main job: NMPC of the 3-MBC train through a 20 ft crosscut turn (crosscut_turn.toml).

Runs headless: ``chs-ocp run problems/crosscut_turn.toml`` with the same options. Writes
result.npz, summary.json, the figures and animation.gif into results/crosscut_turn/ (or
--out DIR)::

    python problems/crosscut_turn.py [--out DIR] [--set KEY=VALUE ...] [--quiet]

Every MBC tracks the maneuver planned for the layout (plans/crosscut_turn_20ft). E.g. ``--set
model.terrain.mu_y=0.35`` runs the plant on a floor 30% less resistant laterally than the
controller believes; ``--set mpc.rti=true`` switches the controller to the real-time
iteration.
"""

from pathlib import Path

from chs_ocp.cli import main_for_scenario

if __name__ == "__main__":
    raise SystemExit(main_for_scenario(Path(__file__).with_suffix(".toml")))
