"""The tightest steady turn a floor allows (chs_ocp.control.steerability): the limit found by
bisection is checked by trims either side of it; a chain's geometric limit does not depend on
the floor or the speed; a turn that exists only within the friction smoothing (eq. 4.19's
lateral resistance smoothed by erf(v / eps)) is told from a Coulomb one by its yaw rate, which
scales with the smoothing velocity."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chs_ocp.control.steerability import tightest_radius
from chs_ocp.control.trim import TrimError, TrimOptions, trim
from chs_ocp.physics.model import load_model

MODELS = Path(__file__).resolve().parents[1] / "models"
ONE = load_model(MODELS / "mbc_coal_dust.toml")
THREE_KEYS = {"terrain.mu_y": 0.72, "terrain.friction_angle_deg": 21.0,
              "terrain.shear_modulus": 0.033}
"""The floor of the NMPC issue on which the chain cannot hold the main job's 8 m turn."""


def test_one_mbc_turns_down_to_where_a_track_reaches_its_limit():
    """On the file floor an MBC at 0.5 m/s turns until its outer track needs more than 1 m/s:
    a trim just outside is within the limit, one just inside needs more; a faster drive turns
    tighter; the turn is not creep (its track ends slide far faster than the smoothing)."""
    found = tightest_radius(ONE, 0.5, max_track_speed=1.0, rtol=1e-3)
    assert found.limit == "track speed" and found.creep is False
    assert 1.0 < found.radius < 3.0 and found.track_speed == pytest.approx(1.0, rel=1e-2)
    _, u = trim(ONE, 0.5, 1.002 * found.radius)
    assert np.max(np.abs(u)) <= 1.0
    with pytest.raises(TrimError) as inside:
        trim(ONE, 0.5, 0.998 * found.radius, TrimOptions(max_track_speed=1.0))
    assert inside.value.kind == "track speed"
    faster = tightest_radius(ONE, 0.5, max_track_speed=1.5, rtol=1e-3, check_creep=False)
    assert faster.radius < 0.95 * found.radius
    assert found.yaw_rate * ONE.params.mbcs[0].track_length / 2 > 10 * 0.015


def test_a_chain_on_the_file_floor_is_limited_by_its_geometry():
    """The 3-MBC chain's tightest turn (about 6.2 m) is where a pig no longer reaches: the same
    at 0.5 and 0.2 m/s and, to 1 % (the MBCs' side-slip angles, which move the pins, depend on
    the floor), on a slipperier one; the tracks are below their limit."""
    chain = load_model(MODELS / "chs_3mbc.toml")
    fast = tightest_radius(chain, 0.5, rtol=1e-3)
    slow = tightest_radius(chain, 0.2, rtol=1e-3)
    slippery = tightest_radius(load_model(MODELS / "chs_3mbc.toml", {"terrain.mu_y": 0.4}),
                               0.5, rtol=1e-3)
    for found in (fast, slow, slippery):
        assert found.limit == "geometry" and "reach" in found.reason
        assert found.creep is None and found.track_speed < 0.9
    assert 5.0 < fast.radius < 8.0
    assert slow.radius == pytest.approx(fast.radius, rel=2e-3)
    assert slippery.radius == pytest.approx(fast.radius, rel=1e-2)


@pytest.mark.parametrize("eps", [0.015, 0.03])
def test_on_the_three_key_floor_every_steady_turn_is_creep(eps):
    """On the three-key floor the tightest turn is a yaw-rate bound, the same at 0.5 and
    0.2 m/s, of about 0.85 eps per metre of half track length: halving the smoothing velocity
    halves it (creep), where a Coulomb limit would stay."""
    model = load_model(MODELS / "mbc_coal_dust.toml", {**THREE_KEYS, "smoothing.velocity": eps})
    fast = tightest_radius(model, 0.5, max_track_speed=5.0, r_max=1000.0, rtol=1e-3)
    slow = tightest_radius(model, 0.2, max_track_speed=5.0, r_max=1000.0, rtol=1e-3)
    half_track = model.params.mbcs[0].track_length / 2
    for found in (fast, slow):
        assert found.creep is True and found.limit in ("traction", "track speed")
        assert "only by creep" in found.summary()
        assert found.yaw_rate * half_track == pytest.approx(1.27 * eps, rel=0.05)
    assert slow.yaw_rate == pytest.approx(fast.yaw_rate, rel=1e-2)


def _coulomb_limit(model) -> float:
    """The largest ``mu_y`` on which an MBC can skid-steer, from the steady force balance alone
    (Wong's condition; CG centred, slow): the lateral resistance spread evenly along both
    tracks resists with the moment ``mu_y W l / 4`` (eq. 4.19 integrated); the tracks' thrusts,
    each at most ``mu_t W / 2`` with ``mu_t = c A / W + tan(phi)`` (eqs. 4.16-4.18 at full
    slip, A both tracks' area), sum to the rolling resistance ``mu_x W`` and turn with the
    moment ``(F_o - F_i) B / 2``; so ``mu_y <= 2 B (mu_t - mu_x) / l``."""
    p = model.params
    mbc, terrain = p.mbcs[0], p.terrain
    weight = mbc.mass * 9.81
    area = 2 * mbc.track_length * mbc.track_width
    mu_t = terrain.cohesion * area / weight + math.tan(math.radians(terrain.friction_angle_deg))
    return 2 * mbc.tread * (mu_t - terrain.mu_x) / mbc.track_length


@pytest.mark.parametrize("factor", [0.9, 1.1])
def test_the_creep_check_finds_the_coulomb_limit_of_skid_steering(factor):
    """Ten per cent below Wong's limit of ``mu_y`` (about 0.5 on the file floor with a 21 deg
    friction angle) an MBC at 0.2 m/s turns tightly; ten per cent above, every turn it still
    makes is creep."""
    floor = {"terrain.friction_angle_deg": 21.0}
    limit = _coulomb_limit(load_model(MODELS / "mbc_coal_dust.toml", floor))
    assert 0.45 < limit < 0.55
    model = load_model(MODELS / "mbc_coal_dust.toml", {**floor, "terrain.mu_y": factor * limit})
    found = tightest_radius(model, 0.2, max_track_speed=5.0, r_max=1000.0, rtol=1e-2)
    if factor < 1.0:
        assert found.creep is not True and found.yaw_rate > 0.1
    else:
        assert found.creep is True and found.yaw_rate < 0.05


def test_a_floor_that_holds_no_turn_in_the_range_says_so():
    model = load_model(MODELS / "mbc_coal_dust.toml", THREE_KEYS)
    found = tightest_radius(model, 0.5, r_min=2.0, r_max=20.0, rtol=1e-2)
    assert math.isinf(found.radius) and found.yaw_rate == 0.0
    assert found.limit in ("traction", "track speed") and "no steady turn" in found.summary()


@pytest.mark.parametrize("kwargs, key", [
    ({"speed": 0.0}, "speed"), ({"max_track_speed": -1.0}, "max_track_speed"),
    ({"r_min": 0.0}, "r_min"), ({"r_min": 5.0, "r_max": 5.0}, "r_max"),
    ({"rtol": float("nan")}, "rtol"),
])
def test_bad_arguments_name_the_argument(kwargs, key):
    arguments = {"speed": 0.5, **kwargs}
    with pytest.raises(ValueError, match=f"tightest_radius: {key} must be"):
        tightest_radius(ONE, **arguments)
