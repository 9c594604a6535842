"""Tests of chs_ocp.viz.plots on short simulated runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from chs_ocp.runs.scenario import load_scenario
from chs_ocp.runs.simulate import run_simulation
from chs_ocp.viz.plots import plot_result
from chs_ocp.viz.topview import animate_result, draw_train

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
    pose = model.initial_state(e_d=2.0)[: model.n_plant].reshape(3, 6)[:, :3]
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


@pytest.fixture(scope="module")
def tail_run():
    """A 1 s pull-away of the 3-MBC train whose last pig rides on a fixed rail."""
    from chs_ocp import load_model, simulate

    model = load_model(ROOT / "models" / "chs_3mbc.toml", overrides={"tail": True})
    model = model.with_tail_rail(-5.0, 2.0, 0.3)
    result = simulate(model, model.initial_state(), [0.2] * 6, 1.0)
    assert result.success, result.message
    return result, model


def test_tail_pig_dolly_and_rail_are_drawn(tail_run):
    result, model = tail_run
    params = model.params
    rail = model.options.tail_rail
    pose = result.x[-1, : model.n_plant].reshape(3, 6)[:, :3]
    e_d = np.array([result.outputs[f"e_D_{k}"][-1] for k in (2, 3, 4)])
    ax = Figure().add_subplot()
    patches = draw_train(ax, params, pose, e_d, rail=rail)
    assert len(patches) == 4 * 3 + params.n_pig + 2
    u = np.array([np.cos(rail[2]), np.sin(rail[2])])
    tail_dolly = np.asarray(rail[:2]) + e_d[2] * u
    pin = pose[2, :2] - params.mbcs[2].rear_pin_offset * np.array([np.cos(pose[2, 2]),
                                                                     np.sin(pose[2, 2])])
    bar = patches[4 * 3 + 2].get_xy()[:4]  # pig 3: tail dolly -> pin of MBC 3
    np.testing.assert_allclose(bar.mean(axis=0), 0.5 * (tail_dolly + pin), atol=1e-9)
    rail_bar, dolly = (p.get_xy()[:4] for p in patches[-2:])
    ends = np.asarray(rail[:2]) + np.outer((params.dolly.travel_min, params.dolly.travel_max), u)
    np.testing.assert_allclose(rail_bar.mean(axis=0), ends.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(dolly.mean(axis=0), tail_dolly, atol=1e-9)


def test_tail_dolly_is_in_the_time_series_and_the_metrics(tail_run, tmp_path):
    from chs_ocp.runs.common import simulation_metrics
    from chs_ocp.viz.plots import _indices

    result, model = tail_run
    assert list(_indices("dolly", model.params)) == [2, 3, 4]
    assert list(_indices("pig", model.params)) == [1, 2, 3]
    files = plot_result(result, model, tmp_path)
    assert {"dollies.png", "normal_forces.png", "pin_forces.png"} <= {f.name for f in files}
    metrics = simulation_metrics(result, model)
    assert len(metrics["max_dolly_excursion_m"]) == 3
    e_tail = result.outputs["e_D_4"]
    dolly = model.params.dolly
    tail_margin = np.min(np.minimum(e_tail - dolly.travel_min, dolly.travel_max - e_tail))
    assert metrics["min_dolly_margin_m"] <= tail_margin
    assert metrics["max_dolly_residual_N"] == pytest.approx(
        np.max(np.abs(result.outputs["dolly_residual"])))
    animate_result(result, model, tmp_path / "a.gif", max_frames=3)
