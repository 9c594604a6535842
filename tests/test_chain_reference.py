"""The chain with friction against an independent reference (tests/reference_chain.py).

The reference shares no code and no derivation with the package: maximal coordinates with
Lagrange multipliers, the seed's sign enumeration for ``|N|``, and adaptive quadrature of the
track-terrain integrals (eqs. 4.2-4.21) with the pig and dolly loads. It is first checked on its
own (conservation without friction, a sliding-dolly train solved by hand, the statics of the
pressure), then the model is compared with it at many states for N = 2, 3, 4 and a tail train:
the exact oracle to 1e-8, the smoothed model against the reference with the same smoothing -
the seed's equations, and the relaxed formulation with its extra states at the steady sliding
contact (which must give the seed's forces).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference_chain import G, ReferenceChain, Smoothing, cross, seed_pressure
from scipy.integrate import quad

import chs_ocp as chs
from chs_ocp.physics.chain import exact_accelerations

MODEL_FILE = "models/chs_3mbc.toml"
FRICTIONLESS_FILE = "models/frictionless_3mbc.toml"
RAIL = (-4.0, 1.5, 0.2)
EXACT_RTOL = 1e-8
"""The issue's bound: quadrature at 1e-13 and two dense solves are far more accurate."""
FORMULATIONS = ["seed", "relaxed"]


def model_for(file: str, n: int, tail: bool = False, **overrides) -> chs.Model:
    model = chs.load_model(file, overrides={"n_mbc": n, "tail": tail, **overrides})
    return model.with_tail_rail(*RAIL) if tail else model


def unit(a: float) -> np.ndarray:
    return np.array([math.cos(a), math.sin(a)])


def chain_state(model, rng, kind: str) -> np.ndarray:
    """A consistent state, built from the back of the train forward.

    ``kind``: ``"random"`` (headings, pig angles, dolly positions and velocities at random),
    ``"turn"`` (the train on a left arc, every MBC yawing), ``"end_zone"`` (every dolly
    0.05 m from a travel limit, where the end-zone friction is about ten times the plain one).
    Velocities are drawn independently per MBC, so the dollies slide in either direction.
    """
    p = model.params
    d = p.dolly
    n = p.n_mbc
    if kind == "turn":
        headings = [0.5 - 0.22 * j for j in range(n)]  # MBC 1 furthest into the left turn
    else:
        headings = list(rng.normal(0.0, 0.15, n))
    if kind == "end_zone":
        e_ds = [d.travel_max - 0.05 if k % 2 else d.travel_min + 0.05 for k in range(n + 1)]
    else:
        e_ds = list(rng.uniform(d.travel_min + 0.1, d.travel_max - 0.1, n + 1))
    poses = [None] * n
    if p.tail:
        base, base_heading = np.array(RAIL[:2]), RAIL[2]
        start = n - 1
        dolly = base + e_ds[n] * unit(base_heading)
        theta_p = 0.5 * (base_heading + headings[n - 1])
        pin = dolly + p.pig.length * unit(theta_p)
        centre = pin + p.mbcs[n - 1].rear_pin_offset * unit(headings[n - 1])
        poses[n - 1] = (centre, headings[n - 1])
    else:
        start = n - 1
        poses[n - 1] = (rng.normal(0.0, 5.0, 2), headings[n - 1])
    for j in range(start - 1, -1, -1):  # MBC j in front of MBC j+1
        centre_b, heading_b = poses[j + 1]
        dolly = centre_b + e_ds[j + 1] * unit(heading_b)
        theta_p = 0.5 * (heading_b + headings[j]) + rng.normal(0.0, 0.03)
        pin = dolly + p.pig.length * unit(theta_p)
        poses[j] = (pin + p.mbcs[j].rear_pin_offset * unit(headings[j]), headings[j])
    x = []
    for centre, heading in poses:
        if kind == "turn":
            vx, vy, om = 0.5 + rng.normal(0, 0.02), rng.normal(0, 0.01), 0.06 + rng.normal(0, 0.01)
        else:
            vx, vy, om = rng.uniform(0.2, 0.9), rng.normal(0.0, 0.03), rng.normal(0.0, 0.05)
        x += [centre[0], centre[1], heading, vx, vy, om]
    x = np.array(x)
    assert model.check_state(model.extend(x, np.zeros(model.nu))) is None
    return x


def track_speeds(model, x, rng) -> np.ndarray:
    """Track speeds that drive (slip 2-15 %) or, for a few tracks, brake the MBC."""
    u = []
    for j, m in enumerate(model.params.mbcs):
        vx, _, om = x[6 * j + 3 : 6 * j + 6]
        for ground in (vx + 0.5 * m.tread * om, vx - 0.5 * m.tread * om):
            slip = rng.uniform(0.02, 0.15) if rng.uniform() < 0.8 else -rng.uniform(0.01, 0.05)
            u.append(ground / (1.0 - slip))
    return np.array(u)


def oracle(model, x, u) -> tuple[np.ndarray, dict, tuple]:
    """The package's exact oracle: accelerations and constraint forces (w unpacked)."""
    system = model.exact().functions().system
    w, solves = exact_accelerations(system, x, u)
    n, links = model.n_mbc, model.n_mbc - 1 + int(model.params.tail)
    nudot = np.array([w[9 * j : 9 * j + 3] for j in range(n)])
    forces = {}
    for i in range(links):
        lm = w[9 * i + 3 : 9 * i + 9]
        k = i + 2
        forces.update({f"F_PM_x_{i + 1}": lm[0], f"F_PM_y_{i + 1}": lm[1],
                       f"F_DP_x_{i + 1}": lm[2], f"F_DP_y_{i + 1}": lm[3], f"N_{k}": lm[4]})
        if i < n - 1:
            forces[f"T_{k}"] = lm[5]
    patterns = list(np.ndindex(*([2] * links)))
    signs = tuple(1.0 - 2.0 * s for s in patterns[solves - 1])
    return nudot, forces, signs


def assert_close_groups(actual: dict, expected: dict, rtol: float, context: str) -> None:
    """Each group of outputs (same prefix) agrees to ``rtol`` of the group's largest value."""
    groups: dict[str, list[str]] = {}
    for name in expected:
        groups.setdefault(name.rsplit("_", 1)[0].rstrip("_xy"), []).append(name)
    for prefix, names in groups.items():
        scale = max(abs(expected[k]) for k in names) + 1e-300
        for k in names:
            assert abs(actual[k] - expected[k]) <= rtol * scale, (
                f"{context}: {k} = {actual[k]!r}, reference {expected[k]!r} "
                f"(group {prefix} scale {scale:.3g}, rtol {rtol})")


def body_nudot_close(actual: np.ndarray, expected: np.ndarray, rtol: float, context: str):
    scale = np.max(np.abs(expected))
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rtol * scale, err_msg=context)


CASES = [(2, False), (3, False), (4, False), (3, True)]
CASE_IDS = ["N2", "N3", "N4", "N3-tail"]


# ------------------------------------------------------------------ the reference alone
@pytest.mark.parametrize(("n", "tail"), CASES, ids=CASE_IDS)
def test_reference_without_friction_conserves_energy_and_momenta(n, tail):
    """c = phi = mu = 0 and no end-zone friction: the constraint forces do no work
    (dKE/dt = 0) and are internal (d/dt of linear and angular momentum = 0; with a tail the
    rail does no work but does push, so only the power is checked there). Instantaneous
    balances at random states, so the tolerance is round-off (1e-9 of the largest term)."""
    model = model_for(FRICTIONLESS_FILE, n, tail)
    ref = ReferenceChain(model.params, tail_rail=RAIL)
    rng = np.random.default_rng(n + 10 * tail)
    for kind in ("random", "turn"):
        x = chain_state(model, rng, kind)
        bodies = ref.velocities(x)
        qdd = ref.accelerations(x, np.zeros(2 * n))
        acc = [(qdd[3 * b.index : 3 * b.index + 2], qdd[3 * b.index + 2]) for b in bodies]
        power = [b.mass * b.vel @ a + b.inertia * b.omega * al for b, (a, al) in
                 zip(bodies, acc, strict=True)]
        scale = max(abs(t) for t in power) + 1e-12
        assert abs(sum(power)) < 1e-9 * max(scale, 1.0), power
        assert scale > 10.0  # [W]: the bodies do exchange energy (the check is not 0 = 0)
        if not tail:
            force = sum(b.mass * a for b, (a, _) in zip(bodies, acc, strict=True))
            torque = sum(b.mass * cross(b.pos, a) + b.inertia * al
                         for b, (a, al) in zip(bodies, acc, strict=True))
            f_scale = max(np.linalg.norm(b.mass * a) for b, (a, _) in zip(bodies, acc,
                                                                          strict=True))
            assert np.linalg.norm(force) < 1e-9 * f_scale
            assert abs(torque) < 1e-9 * f_scale * 50.0  # arms of tens of metres


def test_reference_sliding_dolly_train_solved_by_hand():
    """Two MBCs on a straight line, MBC 1 faster (its dolly slides forward on MBC 2).

    By symmetry nothing acts sideways (N = 0), so the dolly friction is ``mu (m_D + m_P/2) g``
    (4.36) and acts backwards on the dolly and forwards on MBC 2 (4.39). The pig trails MBC 1
    rigidly along x, the dolly under the pig's rear end with it, hence by hand:
    ``a_1 = (F_1 - R_1 - f) / (m + m_P + m_D)``, ``a_2 = (F_2 - R_2 + f) / m``,
    ``F_PM_x = -(m_P + m_D) a_1 - f`` (pig and dolly pulled by the pin),
    ``F_DP_x = -m_D a_1 - f``. The track forces come from the reference's quadrature."""
    model = model_for(MODEL_FILE, 2)
    p = model.params
    ref = ReferenceChain(p)
    x = model.initial_state(speed=0.5)[: model.n_plant]
    x[3] = 0.6  # MBC 1 at 0.6 m/s, MBC 2 at 0.5 m/s: v_D = +0.1 m/s
    u = np.array([0.63, 0.63, 0.52, 0.52])
    solutions = ref.solve(x, u)  # N = 0: both signs of N are consistent, and equal
    sol = solutions[0]
    for other in solutions[1:]:
        np.testing.assert_allclose(other.nudot, sol.nudot, rtol=0, atol=1e-12)
    f = sol.forces
    mu = 0.1 + 1.9 * (math.exp(-math.log(100) * (2.0 - 0.5) / 0.3) * 2)  # mid-travel e_D = 2
    friction = mu * (p.dolly.mass + 0.5 * p.pig.mass) * G
    assert f["v_D_2"] == pytest.approx(0.1, rel=1e-12)
    assert f["N_2"] == pytest.approx(0.0, abs=1e-6)
    assert f["f_D_2"] == pytest.approx(friction, rel=1e-12)
    pull = [f[f"F_R_{j}"] + f[f"F_L_{j}"] - f[f"R_R_{j}"] - f[f"R_L_{j}"] for j in (1, 2)]
    m, m_p, m_d = p.mbcs[0].mass, p.pig.mass, p.dolly.mass
    a1 = (pull[0] - friction) / (m + m_p + m_d)
    a2 = (pull[1] + friction) / m
    assert sol.nudot[0] == pytest.approx([a1, 0.0, 0.0], abs=1e-9 * abs(a1))
    assert sol.nudot[1] == pytest.approx([a2, 0.0, 0.0], abs=1e-9 * abs(a1))
    assert f["F_PM_x_1"] == pytest.approx(-(m_p + m_d) * a1 - friction, rel=1e-9)
    assert f["F_DP_x_1"] == pytest.approx(-m_d * a1 - friction, rel=1e-9)
    assert abs(pull[0]) > 10 * friction  # the tracks do drive: the case is not degenerate


def test_reference_pressure_is_in_static_equilibrium():
    """Eqs. 4.3-4.4 and 4.7: the pressure of 4.5-4.11 balances the weight, the pin loads and
    their moments (integrated by quadrature), for an MBC with CG offsets."""
    m = chs.load_model(MODEL_FILE).params.mbcs[1].replace(cg_offset_x=0.2, cg_offset_y=-0.1)
    loads = [(-24000.0, -m.rear_pin_offset), (-29000.0, 2.7)]
    pr = seed_pressure(m, loads)
    half, w, b = 0.5 * m.track_length, m.track_width, m.tread

    def integral(fn):
        return quad(fn, -half, half, epsabs=0, epsrel=1e-13)[0]

    right = integral(lambda x: w * (pr.right[0] + pr.right[1] * x))
    left = integral(lambda x: w * (pr.left[0] + pr.left[1] * x))
    moment_y = integral(lambda x: x * w * (pr.right[0] + pr.left[0]
                                           + (pr.right[1] + pr.left[1]) * x))
    weight = m.mass * G
    assert right + left == pytest.approx(weight + 24000.0 + 29000.0, rel=1e-12)  # 4.3
    assert moment_y == pytest.approx(weight * 0.2 + 24000.0 * -m.rear_pin_offset
                                     + 29000.0 * 2.7, rel=1e-12)  # 4.4
    assert 0.5 * b * (left - right) == pytest.approx(weight * -0.1, rel=1e-12)  # 4.7


# ------------------------------------------------------------- the model against it
def states_of(model, seed: int):
    """Twelve states of every kind with their track speeds."""
    rng = np.random.default_rng(seed)
    out = []
    for kind in ("random",) * 6 + ("turn",) * 3 + ("end_zone",) * 3:
        x = chain_state(model, rng, kind)
        out.append((kind, x, track_speeds(model, x, rng)))
    return out


@pytest.mark.parametrize(("n", "tail"), CASES, ids=CASE_IDS)
def test_exact_oracle_matches_the_reference(n, tail):
    """The seed's exact model (sign enumeration of chs_ocp.physics.chain) = reference to 1e-8:
    MBC accelerations (4.30-4.32, 4.39-4.41), pin forces, dolly normal forces and torques
    (4.33-4.38), and the consistent sign pattern; the exact outputs' track forces
    (4.12-4.21) and dolly friction too. The states cover dollies sliding both ways, the
    end zones, and a train in a turn; the reference finds exactly one consistent pattern."""
    model = model_for(MODEL_FILE, n, tail).seed()
    ref = ReferenceChain(model.params, tail_rail=RAIL)
    exact_outputs = model.exact().outputs()
    slide = []
    for kind, x, u in states_of(model, 100 + n + 10 * tail):
        solutions = ref.solve(x, u)
        assert len(solutions) == 1, f"{kind}: {len(solutions)} consistent sign patterns"
        (sol,) = solutions
        nudot, forces, signs = oracle(model, x, u)
        context = f"N={n} tail={tail} {kind}"
        assert signs == sol.signs, context
        body_nudot_close(nudot, sol.nudot, EXACT_RTOL, context)
        assert_close_groups(forces, {k: sol.forces[k] for k in forces}, EXACT_RTOL, context)
        out = exact_outputs(x=x, u=u)
        named = {k: float(out[k]) for k in sol.forces if k in out}
        assert_close_groups(named, {k: sol.forces[k] for k in named}, EXACT_RTOL, context)
        slide += [sol.forces[f"v_D_{k}"] for k in range(2, n + 1 + int(tail))]
    assert min(slide) < -1e-3 and max(slide) > 1e-3  # dollies slide forwards and backwards


def sliding_state(model, x, u, sol) -> np.ndarray:
    """The model's state at plant state ``x`` in the steady sliding contact of ``sol``.

    Seed: ``x``. Relaxed: the slips and filtered velocities at their fixed point (4.14 slip,
    ``vyf = v_y``, ``wf = omega``) and every bristle deflected to carry the reference's dolly
    friction, ``z = f_D / sigma0`` (at ``|z| = z_ss`` the bristle force is ``sigma0 z``).
    """
    full = model.extend(x, u)
    if model.relaxed:
        dollies = range(2, model.n_mbc + 1 + int(model.params.tail))
        sigma0 = model.params.formulation.rail_stiffness
        full[model.nx - len(dollies):] = [sol.forces[f"f_D_{k}"] / sigma0 for k in dollies]
    return full


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize(("n", "tail"), CASES, ids=CASE_IDS)
def test_smoothed_model_matches_the_smoothed_reference(n, tail, formulation):
    """Smoothed model (erf smoothing at the model file's scales, |N| by 3 Newton steps) =
    the reference with the same smoothing (quadrature, |N| to convergence).

    Tolerance 1e-6 relative: the only approximation on the model's side is the truncated
    Newton iteration, whose last step (``dolly_residual``) is checked to be below 1e-5 of
    the normal forces (measured: up to 1.5e-6); Newton converges quadratically, so the error
    left after that step is smaller still. The smoothing itself is not negligible at these
    states (the exact reference differs by far more than the tolerance), so the comparison
    does check the smoothed equations. The relaxed formulation at the steady sliding contact
    (:func:`sliding_state`) has the seed's track forces (4.12-4.21), and its bristles carry
    the Coulomb force on the right-hand side of the chain equations; steady sliding gives
    the exact Coulomb sign (no ``eps_d``: a dolly of these states slides at 4.5e-5 m/s,
    where the seed's smoothed sign is 0.4)."""
    model = model_for(MODEL_FILE, n, tail, **{"formulation.name": formulation})
    s = model.params.smoothing
    eps_d = 0.0 if model.relaxed else s.dolly_velocity
    ref = ReferenceChain(model.params, Smoothing(s.velocity, s.force, eps_d), tail_rail=RAIL)
    exact_ref = ReferenceChain(model.params, tail_rail=RAIL)
    outputs, dynamics = model.outputs(), model.dynamics()
    effect = 0.0
    for kind, x, u in states_of(model, 200 + n + 10 * tail):
        (sol,) = ref.solve(x, u)
        state = sliding_state(model, x, u, sol)
        out = outputs(x=state, u=u)
        xdot = np.array(dynamics(state, u)).ravel()
        nudot = np.array([xdot[6 * j + 3 : 6 * j + 6] for j in range(n)])
        context = f"N={n} tail={tail} {formulation} {kind}"
        body_nudot_close(nudot, sol.nudot, 1e-6, context)
        named = {k: float(out[k]) for k in sol.forces if k in out}
        assert_close_groups(named, {k: sol.forces[k] for k in named}, 1e-6, context)
        normal = max(abs(sol.forces[f"N_{k}"]) for k in range(2, n + 1 + int(tail)))
        assert float(out["dolly_residual"]) < 1e-5 * max(normal, 1.0), context
        exact_nudot = exact_ref.solve(x, u)[0].nudot
        effect = max(effect, np.max(np.abs(exact_nudot - sol.nudot)) / np.max(np.abs(
            sol.nudot)))
    assert effect > 1e-4  # the smoothing matters here >> 1e-6: the comparison can fail
