"""Tests of chs_ocp.plots on short simulated runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from chs_ocp.plots import plot_result
from chs_ocp.runs import run_simulation
from chs_ocp.scenario import load_scenario
from chs_ocp.topview import animate_result, draw_train

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
COMMON = ["path.png", "speeds.png", "slips.png", "forces.png"]
TRAIN = ["dollies.png", "normal_forces.png", "pin_forces.png"]


@pytest.fixture(scope="module", params=["mbc_turn", "open_loop_turn"])
def run(request):
    """A 1.5 s run of a shipped scenario: (result, model)."""
    scenario = load_scenario(ROOT / "problems" / f"{request.param}.toml",
                             {"simulate.t_final": 1.5})
    model = scenario.load_model()
    return run_simulation(scenario, model), model


def test_plot_result_writes_every_figure(run, tmp_path):
    result, model = run
    files = plot_result(result, model, tmp_path / "figs")
    expected = COMMON + (TRAIN if model.n_mbc >= 2 else [])
    assert [f.name for f in files] == expected
    for f in files:
        assert f.read_bytes()[:8] == PNG_MAGIC
        with Image.open(f) as image:
            assert min(image.size) > 200


def test_animate_result_writes_a_small_gif(run, tmp_path):
    result, model = run
    path = animate_result(result, model, tmp_path / "animation.gif", max_frames=10)
    assert path.stat().st_size > 0
    with Image.open(path) as image:
        assert image.format == "GIF" and image.n_frames == 10


def test_background_polygons_and_callable(run, tmp_path):
    result, model = run
    pillar = [(5.0, 4.0), (15.0, 4.0), (15.0, 14.0), (5.0, 14.0)]
    drawn = []
    plot_result(result, model, tmp_path / "poly", background=[pillar])
    animate_result(result, model, tmp_path / "cb.gif", max_frames=3,
                   background=lambda ax: drawn.append(ax))
    assert (tmp_path / "poly" / "path.png").stat().st_size > 0 and len(drawn) == 1


def test_draw_train_outlines_match_the_geometry():
    model = load_scenario(ROOT / "problems" / "open_loop_turn.toml").load_model()
    pose = model.initial_state(e_d=2.0).reshape(3, 6)[:, :3]
    ax = Figure().add_subplot()
    patches = draw_train(ax, model.params, pose, np.array([2.0, 2.0]))
    assert len(patches) == 4 * 3 + 2
    mbc, pig = model.params.mbcs[0], model.params.pig
    body = patches[0].get_xy()[:4]
    np.testing.assert_allclose(np.ptp(body, axis=0), [mbc.body_length, mbc.body_width])
    bar = patches[-2].get_xy()[:4]  # pig 1: from the dolly on MBC 2 to the pin of MBC 1
    pin_x = pose[0, 0] - mbc.rear_pin_offset
    np.testing.assert_allclose([bar[:, 0].max(), np.ptp(bar[:, 0]), np.ptp(bar[:, 1])],
                               [pin_x, pig.length, pig.width])
