"""The model facade: lift-off validation, names, initial states, cached functions."""

from __future__ import annotations

import math

import numpy as np
import pytest

import chs_ocp as chs

TRAIN = "models/chs_3mbc.toml"


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"mbc.cg_offset_x": 0.55}, "mbc.cg_offset_x"),  # beyond l/6 = 0.5 m: rear lifts
        ({"mbc.cg_offset_y": 1.15}, "mbc.cg_offset_y"),  # beyond B/2 = 1.1 m: right lifts
        ({"pig.mass": 60000.0}, "pig.mass"),  # heavy pig on the rear pin lifts the front
        ({"dolly.mass": 60000.0}, "dolly.travel_max"),  # heavy dolly far forward
    ],
)
def test_lift_off_is_rejected_naming_file_and_key(overrides, key):
    """A CG offset or pin load making the linear pressure negative at a track end (4.5-4.11)."""
    with pytest.raises(chs.ModelFileError) as err:
        chs.load_model(TRAIN, overrides=overrides)
    assert err.value.key == key
    assert "chs_3mbc.toml" in str(err.value) and key in str(err.value)


def test_lift_off_threshold_is_l_over_6():
    """Linear pressure with the CG at e_x stays >= 0 up to e_x = l/6 (eqs. 4.5-4.6)."""
    chs.load_model("models/mbc_coal_dust.toml", overrides={"mbc.cg_offset_x": 0.49})
    with pytest.raises(chs.ModelFileError):
        chs.load_model("models/mbc_coal_dust.toml", overrides={"mbc.cg_offset_x": 0.51})


def test_names_follow_design():
    model = chs.load_model(TRAIN)
    assert model.state_names[:6] == ("X_1", "Y_1", "theta_1", "vx_1", "vy_1", "omega_1")
    assert model.input_names == ("VtR_1", "VtL_1", "VtR_2", "VtL_2", "VtR_3", "VtL_3")
    names = set(model.output_names)
    for expected in ("F_R_1", "F_L_3", "R_R_2", "F_lat_1", "M_r_2", "slip_R_3", "theta_P_2",
                     "e_D_2", "e_D_3", "v_D_3", "N_2", "T_3", "F_PM_x_1", "F_PM_y_2",
                     "F_DP_x_1", "F_DP_y_2", "d_1", "R_t_1"):
        assert expected in names
    assert "e_D_1" not in names and "theta_P_3" not in names
    f = model.dynamics()
    assert f.name_in() == ["x", "u"] and f.name_out() == ["xdot"]
    assert model.outputs().name_out() == list(model.output_names)
    assert model.dynamics() is f  # built once and cached


def test_initial_state_is_consistent_straight_train():
    model = chs.load_model(TRAIN)
    x0 = model.initial_state(x=10.0, y=-2.0, theta=math.radians(30), speed=0.4, e_d=1.0)
    assert model.check_state(x0) is None
    out = model.outputs()(x=x0, u=np.full(6, 0.4))
    assert float(out["e_D_2"]) == pytest.approx(1.0)
    assert float(out["theta_P_1"]) == pytest.approx(math.radians(30))
    assert float(out["v_D_3"]) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="travel range"):
        model.initial_state(e_d=5.0)


def test_tail_train_is_laid_out_from_its_rail():
    model = chs.load_model(TRAIN, overrides={"tail": True}).with_tail_rail(1.0, 2.0, 0.5)
    x0 = model.initial_state(e_d=2.0)
    out = model.outputs()(x=x0, u=np.zeros(6))
    assert float(out["e_D_4"]) == pytest.approx(2.0)
    assert x0[2] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="rail"):
        model.initial_state(x=0.0)
