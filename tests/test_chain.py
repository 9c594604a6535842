"""The MBC-Pig-Dolly chain (eqs. 4.30-4.51, sec. 4.4) against checks that do not share its
derivation: conservation laws, hand-derived kinematics, the exact sign-enumerating oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference_chain import ReferenceChain, traction
from scipy.optimize import brentq

import chs_ocp as chs
from chs_ocp.physics.chain import END_ZONE_DECAY, end_zone_friction, exact_accelerations
from chs_ocp.physics.kinematics import link_kinematics

TRAIN = chs.load_model("models/chs_3mbc.toml")
FRICTIONLESS = chs.load_model("models/frictionless_3mbc.toml")
FORMULATIONS = ["seed", "relaxed"]
"""Checks that the issue requires of the relaxed default run on the seed's equations too."""
TIGHT = chs.SimOptions(reltol=1e-11, abstol=1e-11)


def curved_state(model, rng, speed=0.5, spread=0.05):
    """A consistent train state: straight layout with perturbed headings and velocities."""
    x = model.initial_state(speed=speed)
    for j in range(model.n_mbc):
        x[6 * j + 2] += rng.normal(0.0, spread)
        x[6 * j + 3] += rng.normal(0.0, 0.1)
        x[6 * j + 4] += rng.normal(0.0, 0.02)
        x[6 * j + 5] += rng.normal(0.0, 0.03)
    assert model.check_state(x) is None
    return x


def unit(a):
    return np.array([math.cos(a), math.sin(a)])


def normal(a):
    return np.array([-math.sin(a), math.cos(a)])


def body_velocities(model, x, out):
    """Global velocities of every body from the state and the kinematic outputs (no dynamics).

    Returns a list of (mass, inertia, position, velocity, yaw rate) for MBCs, pigs, dollies.
    """
    p = model.params
    bodies = []
    vel, pos, head, rate = [], [], [], []
    for j, m in enumerate(p.mbcs):
        X, Y, th, vx, vy, om = x[6 * j : 6 * j + 6]
        v = vx * unit(th) + vy * normal(th)
        pos.append(np.array([X, Y]))
        vel.append(v)
        head.append(th)
        rate.append(om)
        bodies.append((m.mass, m.yaw_inertia, pos[-1], v, om))
    if p.tail:  # the rail: a fixed frame at the tail-rail pose
        rx, ry, rh = model.options.tail_rail
        pos.append(np.array([rx, ry]))
        vel.append(np.zeros(2))
        head.append(rh)
        rate.append(0.0)
    for j in range(model.n_mbc - 1 + int(p.tail)):
        k = j + 2
        e_d, v_d, th_p = out[f"e_D_{k}"], out[f"v_D_{k}"], out[f"theta_P_{j + 1}"]
        er = p.mbcs[j].rear_pin_offset
        pin = pos[j] - er * unit(head[j])
        v_pin = vel[j] - er * rate[j] * normal(head[j])
        dolly = pos[j + 1] + e_d * unit(head[j + 1])
        v_dolly = vel[j + 1] + v_d * unit(head[j + 1]) + e_d * rate[j + 1] * normal(head[j + 1])
        om_p = np.dot(v_pin - v_dolly, normal(th_p)) / p.pig.length
        bodies.append((p.pig.mass, p.pig.yaw_inertia, 0.5 * (pin + dolly),
                       0.5 * (v_pin + v_dolly), om_p))
        bodies.append((p.dolly.mass, p.dolly.yaw_inertia, dolly, v_dolly, rate[j + 1]))
    return bodies


def invariants(model, res):
    """Kinetic energy, linear momentum and angular momentum about the origin over time."""
    energy, momentum, angular = [], [], []
    for n in range(len(res.t)):
        out = {k: v[n] for k, v in res.outputs.items()}
        bodies = body_velocities(model, res.x[n], out)
        energy.append(sum(0.5 * m * v @ v + 0.5 * i * w**2 for m, i, _, v, w in bodies))
        momentum.append(sum(m * v for m, _, _, v, _ in bodies))
        angular.append(sum(m * (r[0] * v[1] - r[1] * v[0]) + i * w for m, i, r, v, w in bodies))
    return np.array(energy), np.array(momentum), np.array(angular)


def perturbed_start(model, dvx) -> np.ndarray:
    """The straight train at 0.5 m/s with the MBCs' ``v_x`` changed by ``dvx`` (3,) and fixed
    small ``v_y``, ``omega`` perturbations; the contact states at their fixed point."""
    plant = model.initial_state(speed=0.5)[: model.n_plant]
    plant[3::6] += dvx
    plant[4::6] += [0.005, -0.01, 0.008]
    plant[5::6] += [0.01, -0.008, 0.005]
    return model.extend(plant, np.zeros(model.nu))


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_frictionless_chain_conserves_energy_and_momenta(formulation):
    """c = phi = mu = 0: kinetic energy (incl. pigs, dollies), linear and angular momentum."""
    model = chs.load_model("models/frictionless_3mbc.toml",
                           overrides={"formulation.name": formulation})
    # small enough that no dolly reaches a travel limit
    x0 = perturbed_start(model, [0.01, -0.01, 0.005])
    res = chs.simulate(model, x0, np.zeros(6), 30.0, dt=0.1, options=TIGHT)
    assert res.success, res.message
    energy, momentum, angular = invariants(model, res)
    assert np.ptp(energy) / energy[0] < 1e-6
    p_scale = np.linalg.norm(momentum[0])
    assert np.max(np.linalg.norm(momentum - momentum[0], axis=1)) / p_scale < 1e-6
    assert np.max(np.abs(angular - angular[0])) / np.max(np.abs(angular)) < 1e-6
    # the motion is not trivial: the dollies slide and the pigs swing
    assert np.ptp(res.outputs["e_D_2"]) > 0.05
    assert np.ptp(res.outputs["theta_P_1"]) > 0.01


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_tail_dolly_on_fixed_rail_conserves_energy(formulation):
    """tail = true, frictionless: the fixed rail does no work, so kinetic energy is conserved
    (momentum is not: the rail pushes back), and the tail dolly stays on the rail."""
    model = chs.load_model("models/frictionless_3mbc.toml",
                           overrides={"tail": True, "formulation.name": formulation})
    model = model.with_tail_rail(-5.0, 2.0, 0.3)
    plant = model.initial_state()[: model.n_plant]
    plant[3::6] += [0.02, 0.01, -0.01]
    plant[5::6] += [0.004, -0.003, 0.002]
    x0 = model.extend(plant, np.zeros(model.nu))
    assert model.check_state(x0) is None
    res = chs.simulate(model, x0, np.zeros(6), 20.0, dt=0.1, options=TIGHT)
    assert res.success, res.message
    energy, momentum, _ = invariants(model, res)
    assert np.ptp(energy) / energy[0] < 1e-6
    drift = np.max(np.linalg.norm(momentum - momentum[0], axis=1))
    assert drift > 1e-5 * np.linalg.norm(momentum[0])  # >> the integration error (~1e-8)
    assert np.ptp(res.outputs["e_D_4"]) > 0.01
    assert set(model.output_names) >= {"theta_P_3", "e_D_4", "N_4", "F_DP_x_3"}


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_loop_closure_along_trajectory(formulation):
    """Pin - L u_P == dolly on the MBC axis, at every sample of a turning manoeuvre."""
    model = chs.load_model("models/chs_3mbc.toml", overrides={"formulation.name": formulation})
    x0 = model.initial_state(speed=0.5)
    res = chs.simulate(model, x0, lambda t, x: [0.6, 0.45, 0.5, 0.5, 0.5, 0.5] if t < 8
                       else [0.5] * 6, 16.0)
    assert res.success, res.message
    L = model.params.pig.length
    for n in range(len(res.t)):
        x = res.x[n]
        for j in range(model.n_mbc - 1):
            er = model.params.mbcs[j].rear_pin_offset
            pin = x[6 * j : 6 * j + 2] - er * unit(x[6 * j + 2])
            dolly = (x[6 * j + 6 : 6 * j + 8]
                     + res.outputs[f"e_D_{j + 2}"][n] * unit(x[6 * j + 8]))
            np.testing.assert_allclose(pin - L * unit(res.outputs[f"theta_P_{j + 1}"][n]),
                                       dolly, atol=1e-9)
    assert np.ptp(res.state("theta_1")) > 0.1  # it did turn


def test_kinematics_match_hand_derived_accelerations():
    """CasADi's J qdd + Jdot qd equals the hand-derived link accelerations (4.43-4.45).

    Derived by dotting the twice-differentiated loop closure with n_{i+1} and u_{i+1}; b_i
    carries +cos(theta_{i+1}) as SEED-NOTES.md corrects, and the e_i printed in 4.45 has the
    opposite overall sign.
    """
    rng = np.random.default_rng(11)
    er, L = 3.2, 12.2
    fn = link_kinematics(er, L)
    for _ in range(20):
        x = curved_state(TRAIN, rng)
        q = np.r_[x[0:3], x[6:9]]
        qd = np.r_[unit(x[2]) * x[3] + normal(x[2]) * x[4], x[5],
                   unit(x[8]) * x[9] + normal(x[8]) * x[10], x[11]]
        qdd = rng.normal(size=6)
        s, sd, jac, bias, _ = (np.array(v) for v in fn(q, qd))
        sdd = (jac @ qdd + bias.ravel()).ravel()
        s, sd = s.ravel(), sd.ravel()
        e_d, th_p, v_d, om_p = s[0], s[1], sd[0], sd[1]
        th_i, th_j, om_i, om_j = q[2], q[5], qd[2], qd[5]
        dax, day = qdd[0] - qdd[3], qdd[1] - qdd[4]
        cos_pj = L * math.cos(th_p - th_j)
        alpha_p = (-math.sin(th_j) * dax + math.cos(th_j) * day
                   - er * math.cos(th_i - th_j) * qdd[2] - e_d * qdd[5]
                   + er * om_i**2 * math.sin(th_i - th_j) + L * om_p**2 * math.sin(th_p - th_j)
                   - 2 * v_d * om_j) / cos_pj
        a_d = (math.cos(th_j) * dax + math.sin(th_j) * day + er * qdd[2] * math.sin(th_i - th_j)
               + er * om_i**2 * math.cos(th_i - th_j) + L * alpha_p * math.sin(th_p - th_j)
               + L * om_p**2 * math.cos(th_p - th_j) + e_d * om_j**2)
        assert sdd[1] == pytest.approx(alpha_p, rel=1e-9, abs=1e-12)
        assert sdd[0] == pytest.approx(a_d, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_smoothed_converges_to_exact_oracle(seed):
    """The seed's smoothed accelerations -> its sign-enumerating oracle as both smoothing
    scales -> 0 (the seed's equations: the relaxed formulation has no sign problem)."""
    rng = np.random.default_rng(seed)
    exact = TRAIN.exact()
    x = curved_state(TRAIN.seed(), rng)
    u = x[3::6].repeat(2) + rng.normal(0.0, 0.05, 6)
    w, solves = exact_accelerations(exact.functions().system, x, u)
    normal_forces = w[[7, 16]]
    patterns = [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)]  # enumeration order
    assert tuple(np.sign(normal_forces)) == patterns[solves - 1]  # the consistent pattern
    ref = np.concatenate([w[9 * j : 9 * j + 3] for j in range(3)])
    errors = []
    for eps_v, eps_f in ((1e-2, 100.0), (1e-3, 10.0), (1e-4, 1.0), (1e-5, 0.1)):
        model = chs.load_model("models/chs_3mbc.toml", overrides={
            "smoothing.velocity": eps_v, "smoothing.force": eps_f,
            "smoothing.dolly_velocity": 0.1 * eps_v, "formulation.name": "seed"})
        xdot = np.array(model.dynamics()(x, u)).ravel()
        acc = np.concatenate([xdot[6 * j + 3 : 6 * j + 6] for j in range(3)])
        errors.append(np.max(np.abs(acc - ref)) / np.max(np.abs(ref)))
    assert errors[-1] < 1e-3
    assert errors[-1] < errors[0]


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_single_mbc_chain_is_the_one_mbc_model(formulation):
    """N = 1 of the chain builder is the one-MBC model (4.24-4.29): no pins, no dolly, same
    accelerations (relaxed: and the same rates of the slip and filter states)."""
    single = chs.load_model("models/chs_3mbc.toml",
                            overrides={"n_mbc": 1, "formulation.name": formulation})
    alone = chs.load_model("models/mbc_coal_dust.toml",
                           overrides={"formulation.name": formulation})
    assert single.params.mbcs[0] == alone.params.mbcs[0] and single.nx == alone.nx
    rng = np.random.default_rng(2)
    for _ in range(10):
        plant = np.r_[rng.normal(size=3), rng.uniform(0, 1), rng.normal(0, 0.05, 2)]
        u = rng.uniform(-1, 1, 2)
        x = alone.extend(plant, u)
        x[6:] += rng.normal(0.0, 0.05, alone.nx - 6)  # relaxed: off the fixed point
        np.testing.assert_allclose(np.array(single.dynamics()(x, u)),
                                   np.array(alone.dynamics()(x, u)), rtol=1e-12)
    assert set(single.output_names) >= {"F_R_1", "M_r_1", "slip_L_1", "dolly_residual"}


def straight_train_speed(model, track_speed: float) -> float:
    """Steady speed of a straight train, independently of the package: the tractive efforts
    of all tracks (eq. 4.16 by quadrature, tests/reference_chain.py) balance the longitudinal
    resistance of the whole train's weight (4.18: mu_x times the weight of the MBCs, pigs and
    dollies, which all rest on the tracks); the pin and dolly forces are internal."""
    p = model.params
    ref = ReferenceChain(p)
    _, links = ref.configure(model.initial_state())
    pressures = ref.pressures(links)
    weight = (sum(m.mass for m in p.mbcs) + p.n_pig * p.pig.mass
              + (p.n_mbc - 1) * p.dolly.mass) * chs.GRAVITY

    def balance(v):
        return sum(traction(p.terrain, m, pr.right, track_speed, v, 0.0)
                   + traction(p.terrain, m, pr.left, track_speed, v, 0.0)
                   for m, pr in zip(p.mbcs, pressures, strict=True)) - p.terrain.mu_x * weight

    return brentq(balance, 0.5 * track_speed, track_speed, xtol=1e-14)


def test_straight_train_stays_straight():
    """Equal track speeds: no yaw, no lateral motion, the dollies (nearly) still, and the
    train at the speed where traction balances the longitudinal resistance.

    The load differences between the MBCs leave a force on each dolly below its Coulomb
    capacity mu (m_D + m_P/2) g, so the exact model keeps the dollies still; the smoothed
    sign lets them creep like a viscous damper, slower than 0.1 % of the train speed. The
    steady slip is 0.18 % (1.05 mm/s): the mean MBC speed must match the independent
    balance to 2 % of that (the MBCs' traction slopes differ by their pressure slopes), and
    each MBC within the dollies' creep, so a missing resistance (slip 0) fails by 50x.
    """
    res = chs.simulate(TRAIN, TRAIN.initial_state(), [0.6] * 6, 30.0)
    assert res.success, res.message
    for j in range(1, 4):
        assert np.max(np.abs(res.state(f"Y_{j}"))) < 1e-9
        assert np.max(np.abs(res.state(f"theta_{j}"))) < 1e-9
    steady = straight_train_speed(TRAIN, 0.6)
    slip_speed = 0.6 - steady
    assert slip_speed == pytest.approx(1.05e-3, rel=0.05)  # the resistance does matter
    speeds = np.array([res.state(f"vx_{j}")[-1] for j in (1, 2, 3)])
    assert abs(speeds.mean() - steady) < 0.02 * slip_speed
    creep = sum(abs(res.outputs[f"v_D_{k}"][-1]) for k in (2, 3))
    assert np.max(np.abs(speeds - steady)) < creep + 0.02 * slip_speed
    speed = speeds[0]
    d = TRAIN.params.dolly
    capacity = d.friction * (d.mass + 0.5 * TRAIN.params.pig.mass) * chs.GRAVITY
    for k in (2, 3):
        assert abs(res.outputs[f"v_D_{k}"][-1]) < 1e-3 * speed
        assert abs(res.outputs[f"f_D_{k}"][-1]) < capacity
        assert abs(res.outputs[f"N_{k}"][-1]) < 1e-6 * capacity


def test_end_zone_friction_form():
    """Sec. 4.4: mu at the limits is the end-zone value; one zone width inside, +1 % excess."""
    d = TRAIN.params.dolly
    assert end_zone_friction(d, d.travel_min) == pytest.approx(
        d.end_zone_friction + (d.end_zone_friction - d.friction) * math.exp(
            -END_ZONE_DECAY * (d.travel_max - d.travel_min) / d.end_zone_width), rel=1e-12)
    mid = 0.5 * (d.travel_min + d.travel_max)
    assert end_zone_friction(d, mid) == pytest.approx(d.friction, rel=1e-6)
    inside = end_zone_friction(d, d.travel_max - d.end_zone_width)
    assert inside - d.friction == pytest.approx(0.01 * (d.end_zone_friction - d.friction),
                                                rel=1e-6)


def test_end_zone_friction_is_bounded_beyond_the_limits():
    """Beyond a travel limit the coefficient grows to 100 mu_end one zone width out, then
    stays there: optimizer trial points far outside stay finite."""
    d = TRAIN.params.dolly
    one = end_zone_friction(d, d.travel_max + d.end_zone_width)
    assert one == pytest.approx(d.friction + (d.end_zone_friction - d.friction) * 100.0,
                                rel=1e-6)
    assert end_zone_friction(d, d.travel_max + 5.0) == pytest.approx(one, rel=1e-12)
    assert end_zone_friction(d, d.travel_min - 5.0) == pytest.approx(one, rel=1e-12)


def test_pig_angle_does_not_wrap():
    """theta_P follows the MBC headings through +-pi (no 2 pi jump)."""
    for heading in (math.pi - 1e-3, math.pi + 1e-3, -math.pi + 1e-3, 7.0):
        x = TRAIN.initial_state(theta=heading)
        out = TRAIN.outputs()(x=x, u=np.zeros(6))
        assert float(out["theta_P_1"]) == pytest.approx(heading, abs=1e-9)


def test_end_zone_keeps_dolly_inside_travel():
    """A lead MBC running 1 % ahead drags dolly 2 into its front end zone, which holds it."""
    x0 = TRAIN.initial_state(speed=0.5, e_d=3.0)
    res = chs.simulate(TRAIN, x0, [0.505, 0.505, 0.5, 0.5, 0.5, 0.5], 100.0)
    assert res.success, res.message
    e_d, mu = res.outputs["e_D_2"], res.outputs["mu_D_2"]
    d = TRAIN.params.dolly
    assert e_d.max() > d.travel_max - d.end_zone_width  # it entered the end zone
    assert e_d.max() < d.travel_max
    assert mu[-1] > 5 * d.friction  # the end zone, not the plain friction, holds it
    assert res.outputs["v_D_2"][-1] < 0.5 * res.outputs["v_D_2"][len(e_d) // 4]


def test_pin_out_of_reach_is_an_event():
    """A state whose pin is beyond the pig's reach is reported, never integrated through."""
    x = TRAIN.initial_state()
    x[7] += 13.0  # MBC 2 sideways by more than L
    assert "out of the pig's reach" in TRAIN.check_state(x)
    with pytest.raises(ValueError, match="reach"):
        chs.simulate(TRAIN, x, [0.5] * 6, 1.0)


def test_relaxed_dolly_bristles_are_passive_and_internal():
    """No ground forces (c = phi = mu_x = mu_y = 0) but dolly friction (mu = 0.1, end zones
    2.0), relaxed formulation: the bristle forces act between each dolly and its MBC, so the
    linear and angular momenta are conserved (1e-6), and the bristle is passive: the kinetic
    energy plus the elastic energy ``sigma0 z^2 / 2`` of the bristles never increases (beyond
    the integration error, 1e-8 of the energy), and it does decrease (the dollies slide and
    their mountings damp)."""
    model = chs.load_model("models/frictionless_3mbc.toml",
                           overrides={"dolly.friction": 0.1, "dolly.end_zone_friction": 2.0})
    assert model.relaxed
    x0 = perturbed_start(model, [0.05, -0.05, 0.03])
    res = chs.simulate(model, x0, np.zeros(6), 20.0, dt=0.05, options=TIGHT)
    assert res.success, res.message
    kinetic, momentum, angular = invariants(model, res)
    bristles = [k for k, name in enumerate(model.state_names) if name.startswith("z_")]
    elastic = 0.5 * model.params.formulation.rail_stiffness * np.sum(res.x[:, bristles] ** 2,
                                                                     axis=1)
    energy = kinetic + elastic
    assert np.max(np.diff(energy)) <= 1e-8 * energy[0]
    assert energy[-1] < 0.999 * energy[0]
    p_scale = np.linalg.norm(momentum[0])
    assert np.max(np.linalg.norm(momentum - momentum[0], axis=1)) / p_scale < 1e-6
    assert np.max(np.abs(angular - angular[0])) / np.max(np.abs(angular)) < 1e-6
    assert np.max(np.abs(res.x[:, bristles])) > 1e-4  # the bristles did carry load
