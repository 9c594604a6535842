"""The relaxed contact formulation (issue 12): the seed's steady states, without the stiffness.

Checks: its fixed points are the seed's trims exactly (straight, turning both ways, reversing,
dollies near an end zone); the extra states' fixed points are the seed's quasi-static slip
(4.14) and sliding velocities; the fast modes of the seed's smoothed contacts are gone from
the Jacobian's spectrum (straight, turn, at rest with the tracks stopped, dollies in an end
zone) while the seed's are there; the dolly bristle gives the exact Coulomb force (sec. 4.4,
end-zone coefficient) when sliding and holds a force below its capacity without drift; RK4 at
a 20 ms step reproduces a tight CVODES run, where the seed's formulation needs sub-millisecond
steps.
"""

from __future__ import annotations

import math
import shutil
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import chs_ocp as chs
from chs_ocp.config.model_file import ModelFileError
from chs_ocp.config.params import GRAVITY
from chs_ocp.control.steady import rk4_step_limit, steady_state
from chs_ocp.control.trim import TrimOptions, trim
from chs_ocp.physics import smooth
from chs_ocp.physics.relaxed import bristle
from chs_ocp.sim.integrators import SimOptions

MODEL = Path(__file__).resolve().parents[1] / "models" / "chs_3mbc.toml"
RELAXED = {"formulation.name": "relaxed"}


@pytest.fixture(scope="module")
def relaxed():
    return chs.load_model(MODEL, overrides=RELAXED)


def _eigenvalues(model, x, u) -> np.ndarray:
    z = ca.SX.sym("x", model.nx)
    jac = ca.Function("df_dx", [z], [ca.jacobian(model.dynamics()(z, u), z)])
    return np.linalg.eigvals(np.asarray(jac(x), dtype=float))


def test_shipped_models_are_relaxed_and_old_files_keep_the_seed_formulation(tmp_path):
    """Every shipped model file ends with ``[formulation] name = "relaxed"``; a file without
    the table (written before it existed) still loads with the seed's formulation."""
    for name, extra in (("chs_3mbc", 4 * 3 + 2), ("frictionless_3mbc", 4 * 3 + 2),
                        ("mbc_coal_dust", 4)):
        model = chs.load_model(MODEL.with_name(f"{name}.toml"))
        assert model.relaxed and model.nx == model.n_plant + extra, name
    relaxed = chs.load_model(MODEL)
    assert relaxed.state_names[18:21] == ("s_R_1", "s_L_1", "s_R_2")
    assert relaxed.state_names[-2:] == ("z_2", "z_3")
    shutil.copytree(MODEL.parent / "terrain", tmp_path / "terrain")
    text = MODEL.read_text()
    old = tmp_path / "old.toml"
    old.write_text(text[: text.index("[formulation]")])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no notice either: the whole table is optional
        seed = chs.load_model(old)
    assert seed.params.formulation.name == "seed" and seed.nx == 18 and not seed.relaxed
    assert relaxed.seed() == seed  # the same model (the source file is not compared)


@pytest.mark.parametrize(("speed", "radius", "e_d"), [
    (0.5, math.inf, None), (0.5, 12.0, None), (0.5, -12.0, None), (0.3, 30.0, 0.6),
    (-0.3, 20.0, None), (0.8, 50.0, 3.3),
], ids=["straight", "left-12", "right-12", "left-30-near-end-zone", "reverse", "end-zone"])
def test_steady_states_are_the_seeds(relaxed, speed, radius, e_d):
    """At the seed's trim, extended by the extra states' fixed points, every rate of the relaxed
    formulation is the seed's (its velocity rates vanish: a steady state of both)."""
    seed = relaxed.seed()
    found = trim(seed, speed, radius, TrimOptions(e_d=e_d))
    x = relaxed.extend(found.x, found.u)
    rates = np.asarray(relaxed.dynamics()(x, found.u), dtype=float).ravel()
    seed_rates = np.asarray(seed.dynamics()(found.x, found.u), dtype=float).ravel()
    np.testing.assert_allclose(rates[:18], seed_rates, rtol=0, atol=1e-9)
    assert np.max(np.abs(rates[18:])) < 1e-12
    velocity_rows = [6 * j + k for j in range(3) for k in (3, 4, 5)]
    assert np.max(np.abs(rates[velocity_rows])) < 1e-8
    # the relaxed model's own trim is the same motion
    own = trim(relaxed, speed, radius, TrimOptions(e_d=e_d))
    np.testing.assert_allclose(own.x, x, atol=1e-12)


def test_extra_fixed_points_are_the_seeds_slip_and_velocities(relaxed):
    found = trim(relaxed.seed(), 0.5, 12.0)
    x = relaxed.extend(found.x, found.u)
    out = relaxed.seed().outputs()(found.x, found.u)
    names = relaxed.seed().output_names
    for i in range(3):
        for k, side in enumerate("RL"):
            seed_slip = float(out[names.index(f"slip_{side}_{i + 1}")])
            assert x[18 + 2 * i + k] == pytest.approx(seed_slip, rel=1e-12, abs=1e-15)
        assert tuple(x[24 + 2 * i : 26 + 2 * i]) == tuple(found.x[6 * i + 4 : 6 * i + 6])
    np.testing.assert_array_equal(x[30:], 0.0)


def _stiff_states(model):
    """(name, x, u) of the four states of issue 12 for ``model`` (plant states, extended)."""
    straight = trim(model.seed(), 0.5)
    turn = trim(model.seed(), 0.5, 12.0)
    end_zone = trim(model.seed(), 0.5, math.inf, TrimOptions(e_d=0.55))
    rest = model.seed().initial_state()
    zero = np.zeros(model.nu)
    return [("straight", straight.x, straight.u), ("turn", turn.x, turn.u),
            ("rest", rest, zero), ("end zone", end_zone.x, end_zone.u)]


def test_the_stiff_modes_are_gone(relaxed):
    """The seed's smoothed contacts have modes below -1000 1/s (RK4 stable only below
    ~1 ms); the relaxed formulation has none faster than ~100 1/s (RK4 stable beyond 20 ms)
    in the same states."""
    seed = relaxed.seed()
    for name, x, u in _stiff_states(relaxed):
        seed_eigs = _eigenvalues(seed, x, u)
        relaxed_eigs = _eigenvalues(relaxed, relaxed.extend(x, u), u)
        assert np.max(np.abs(seed_eigs)) > 1000.0, name
        assert rk4_step_limit(seed_eigs) < 2e-3, name
        assert np.max(np.abs(relaxed_eigs)) < 150.0, (name, np.max(np.abs(relaxed_eigs)))
        assert rk4_step_limit(relaxed_eigs) > 0.02, name


def test_bristle_slides_with_the_exact_coulomb_force(relaxed):
    """Steady sliding (``zdot = 0``): ``f = sign(v_D) F_c``, no smoothing scale."""
    z, v, capacity = ca.SX.sym("z"), ca.SX.sym("v"), ca.SX.sym("F_c")
    force, zdot = bristle(relaxed.params.formulation, z, v, capacity)
    fn = ca.Function("b", [z, v, capacity], [force, zdot])
    sigma0 = relaxed.params.formulation.rail_stiffness
    for speed in (1e-6, 0.01, 0.3, -0.2):
        for cap in (500.0, 2943.0, 2e4):
            f, rate = (float(r) for r in fn(math.copysign(cap / sigma0, speed), speed, cap))
            assert rate == pytest.approx(0.0, abs=1e-15)
            assert f == pytest.approx(math.copysign(cap, speed), rel=1e-14)


def _dolly_on_rail(law: str, formulation, capacity: float, load: float, ripple: float,
                   mass: float):
    """A dolly of ``mass`` on its rail under a constant ``load`` plus a 1 Hz ripple (a
    fraction of it): position, velocity and (bristle) deflection, with the seed's smoothed
    Coulomb law at ``eps_d = 1e-4 m/s`` or the bristle."""
    t, s = ca.SX.sym("t"), ca.SX.sym("s", 3)
    push = load * (1.0 + ripple * ca.sin(2 * math.pi * t))
    if law == "seed":
        friction, zdot = smooth.sign(s[1], 1e-4) * capacity, 0.0
    else:
        friction, zdot = bristle(formulation, s[2], s[1], capacity)
    rhs = ca.vertcat(s[1], (push - friction) / mass, zdot)
    return ca.integrator("dolly", "cvodes", {"x": s, "t": t, "ode": rhs}, 0.0,
                         [10.0, 600.0], {"reltol": 1e-10, "abstol": 1e-12,
                                                      "max_num_steps": 10**7})


@pytest.mark.parametrize(("ratio", "ripple"), [(0.5, 0.0), (0.9, 0.0), (0.2, 0.2)])
def test_a_sticking_dolly_does_not_drift(relaxed, ratio, ripple):
    """Under a constant force below its capacity, or a rippling one that stays below the
    breakaway deflection (0.3 of the sliding one), the bristle holds the dolly: drift over 10
    minutes below 1 mm; the seed's smoothed Coulomb law creeps centimetres. (A load cycling
    above the breakaway ratchets the dolly along: pre-sliding creep, docs/formulation.md.)"""
    params = relaxed.params
    mass = params.dolly.mass + 0.5 * params.pig.mass
    capacity = params.dolly.friction * mass * 9.80665
    drift = {}
    for law in ("seed", "relaxed"):
        fn = _dolly_on_rail(law, params.formulation, capacity, ratio * capacity, ripple, mass)
        start = np.array([0.0, 0.0, ratio * capacity / params.formulation.rail_stiffness])
        xf = np.asarray(fn(x0=start)["xf"], dtype=float)
        drift[law] = abs(xf[0, 1] - xf[0, 0])
    assert drift["relaxed"] < 1e-3 and drift["seed"] > 1e-2, drift


def test_rk4_at_20_ms_reproduces_cvodes(relaxed):
    """A 20 s turn entry of the 3-MBC train: fixed-step RK4 at 20 ms agrees with CVODES at
    1e-10 to 1e-4 m; the seed's formulation at the same step is off by decimetres (its
    stable step is below 1 ms)."""
    def schedule(t, x):
        k = min(max((t - 2.0) / 10.0, 0.0), 1.0)
        return np.array([0.5 * (1 + 0.05 * k), 0.5 * (1 - 0.05 * k)] * 3)

    errors = {}
    for model in (relaxed, relaxed.seed()):
        x0 = model.initial_state(speed=0.5)
        ref = chs.simulate(model, x0, schedule, 20.0, dt=0.02,
                           options=SimOptions(reltol=1e-10, abstol=1e-10))
        rk4 = chs.simulate(model, x0, schedule, 20.0, dt=0.02, method="rk4",
                           options=SimOptions(substeps=1))
        assert ref.success
        positions = [6 * j + k for j in range(3) for k in (0, 1)]
        errors[model.relaxed] = (np.inf if not rk4.success else
                                 float(np.max(np.abs(rk4.x[-1, positions]
                                                     - ref.x[-1, positions]))))
    assert errors[True] < 1e-4 and errors[False] > 1e-2, errors


@pytest.mark.parametrize(("key", "value", "detail"), [
    ("formulation.name", "lugre", "must be one of 'seed' or 'relaxed'"),
    ("formulation.rail_stiffness", 0.0, "must be >= 1000 [N/m]"),
    ("formulation.relaxation_length", -1.0, "must be >= 0.01 [m]"),
    ("formulation.lateral_time", 0.0, "must be >= 0.0001 [s]"),
    ("dolly.friction", 0.0, "the relaxed formulation's dolly bristle needs friction > 0"),
])
def test_bad_formulation_values_name_the_key(key, value, detail):
    with pytest.raises(ModelFileError) as info:
        chs.load_model(MODEL, overrides={key: value})
    assert f"key '{key}'" in str(info.value) and detail in str(info.value)
    assert "\n" not in str(info.value)


def test_tail_dolly_bristle_on_the_rail():
    """With a tail, the last pig's dolly slides on the fixed rail: a bristle state of its own
    (``z_4``); at rest nothing moves, and a 5 s start follows the seed's within 1 cm (the
    speeds within 0.03 m/s: the slip builds up over the relaxation length)."""
    model = chs.load_model(MODEL, overrides={**RELAXED, "tail": True}).with_tail_rail(
        -40.0, 0.0, 0.0)
    seed = model.seed()
    assert model.nx == seed.nx + 4 * 3 + 3 and model.state_names[-1] == "z_4"
    x0 = model.initial_state()
    rest = np.asarray(model.dynamics()(x0, np.zeros(6)), dtype=float)
    assert np.max(np.abs(rest)) < 1e-12
    runs = [chs.simulate(m, m.initial_state(), [0.3, 0.3] * 3, 5.0) for m in (model, seed)]
    assert all(r.success for r in runs)
    positions = [6 * j + k for j in range(3) for k in range(3)]
    np.testing.assert_allclose(runs[0].x[-1, positions], runs[1].x[-1, positions], atol=1e-2)
    np.testing.assert_allclose(runs[0].x[-1, :18], runs[1].x[-1], atol=3e-2)


def _plant_run(name: str, sets: dict, out: Path):
    from chs_ocp.runs.dispatch import run_scenario
    from chs_ocp.runs.scenario import load_scenario

    problems = Path(__file__).resolve().parents[1] / "problems"
    scenario = load_scenario(problems / f"{name}.toml", sets)
    return run_scenario(scenario, out)


def test_runs_work_on_a_relaxed_plant(tmp_path, monkeypatch):
    """The scenario runs take a relaxed plant: a simulation along the entry agrees with the
    seed's (same clearance, no lateral offset), and the main job's NMPC (its own model the
    nominal seed one, the plant relaxed) keeps the train on the path for 20 s."""
    monkeypatch.setattr("chs_ocp.runs.common.animate_result", lambda *a, **k: None)
    sim = {"simulate.t_final": 10.0}
    seed = _plant_run("entry_to_crosscut_sim", sim, tmp_path / "seed")
    relaxed = _plant_run("entry_to_crosscut_sim", {**sim, "model.formulation.name": "relaxed"},
                         tmp_path / "relaxed")
    assert seed.success and relaxed.success and relaxed.x.shape[1] == 32
    assert relaxed.metrics["min_clearance_m"] == pytest.approx(seed.metrics["min_clearance_m"],
                                                               abs=1e-3)
    mpc = _plant_run("crosscut_turn_10m", {"mpc.t_final": 20.0, "mpc.noise.position": 0.0,
                                       "model.formulation.name": "relaxed"}, tmp_path / "mpc")
    metrics = mpc.metrics  # success needs the whole route (150 s): the first 20 s here
    assert metrics["fallbacks"] == 0 and metrics["min_clearance_m"] > 0.3
    assert metrics["min_dolly_margin_m"] > 0.5 and max(metrics["final_lateral_offset_m"]) < 0.05


def test_default_cvodes_of_a_relaxed_model_is_adams_and_accurate(relaxed):
    """cvodes integrates a relaxed model with Adams (no fast modes): the default run is the
    Adams run, within 1e-4 m of a tight BDF reference; a seed model keeps BDF."""
    def schedule(t, x):
        k = min(max((t - 2.0) / 10.0, 0.0), 1.0)
        return np.array([0.5 * (1 + 0.04 * k), 0.5 * (1 - 0.04 * k)] * 3)

    x0 = relaxed.initial_state(speed=0.5)
    default = chs.simulate(relaxed, x0, schedule, 20.0)
    adams = chs.simulate(relaxed, x0, schedule, 20.0, options=SimOptions(multistep="adams"))
    reference = chs.simulate(relaxed, x0, schedule, 20.0,
                             options=SimOptions(reltol=1e-12, abstol=1e-12, multistep="bdf",
                                                max_num_steps=10**6))
    np.testing.assert_array_equal(default.x, adams.x)
    positions = [6 * j + k for j in range(3) for k in (0, 1)]
    assert np.max(np.abs(default.x[-1, positions] - reference.x[-1, positions])) < 1e-4
    seed = relaxed.seed()
    xs = seed.initial_state(speed=0.5)
    np.testing.assert_array_equal(
        chs.simulate(seed, xs, schedule, 5.0).x,
        chs.simulate(seed, xs, schedule, 5.0, options=SimOptions(multistep="bdf")).x)


@pytest.mark.parametrize("case", ["start", "step", "stop"])
def test_transients_converge_to_the_seeds(relaxed, case):
    """Start from rest, a 4 % track-speed step into a turn, a stop: the relaxed transients
    differ from the seed's only while the slip builds over its relaxation length and the shear
    compliance unloads (a few cm, a heading lag of about 0.01 rad), and end in the same motion.
    The stop is where the seed's formulation is singular: its cvodes run fails once the tracks
    stand (the NaN of the stopped-track slip), so the seed is integrated with IDAS there; the
    relaxed one takes the default cvodes to rest."""
    seed = relaxed.seed()
    run = {"start": (0.0, lambda t, x: np.full(6, 0.5)),
           "step": (0.5, lambda t, x: np.array([0.52, 0.48] * 3) if t >= 1 else np.full(6, 0.5)),
           "stop": (0.5, lambda t, x: np.zeros(6) if t >= 1 else np.full(6, 0.5))}
    speed, schedule = run[case]
    seed_run = chs.simulate(seed, seed.initial_state(speed=speed), schedule, 20.0,
                            method="idas" if case == "stop" else None)
    relaxed_run = chs.simulate(relaxed, relaxed.initial_state(speed=speed), schedule, 20.0)
    assert seed_run.success and relaxed_run.success
    a, b = seed_run.x[-1], relaxed_run.x[-1, :18]
    velocities = [6 * j + k for j in range(3) for k in (3, 4, 5)]
    positions = [6 * j + k for j in range(3) for k in (0, 1)]
    headings = [6 * j + 2 for j in range(3)]
    np.testing.assert_allclose(b[velocities], a[velocities], atol=1e-4)
    assert np.max(np.abs(b[positions] - a[positions])) < (0.2 if case == "step" else 0.05)
    assert np.max(np.abs(b[headings] - a[headings])) < 0.02


@pytest.mark.parametrize("speeds", [[0.8] * 6, [0.52, 0.48] * 3])
def test_steady_state_of_the_relaxed_chain_sticks_its_dollies(speeds):
    """``steady_state`` of the relaxed train at fixed poses (straight, and a curvature the
    poses do not fit): every rate of the velocities and contact states vanishes (1e-9); every
    dolly either sticks (``v_D = 0`` with a bristle load within its capacity; the seed's
    smoothed friction lets it creep at ~1e-4 m/s) or slides with the bristle at its Coulomb
    capacity; the velocities are the seed's to 1e-3 m/s."""
    relaxed = chs.load_model(MODEL)
    u = np.asarray(speeds)
    guess = relaxed.initial_state(speed=0.6)[: relaxed.n_plant]
    x, residual = steady_state(relaxed, u, guess)
    assert residual < 1e-9
    rates = np.asarray(relaxed.dynamics()(x, u)).ravel()
    assert np.abs(rates[relaxed.n_plant :]).max() < 1e-9
    out = relaxed.outputs()(x=x, u=u)
    sigma0 = relaxed.params.formulation.rail_stiffness
    for k in (2, 3):
        normal = float(smooth.abs_(float(out[f"N_{k}"]), relaxed.params.smoothing.force))
        capacity = float(out[f"mu_D_{k}"]) * (normal + (
            relaxed.params.dolly.mass + 0.5 * relaxed.params.pig.mass) * GRAVITY)
        force, v_d = x[relaxed.state_names.index(f"z_{k}")] * sigma0, float(out[f"v_D_{k}"])
        if abs(v_d) < 1e-7:  # sticking (to the root's tolerance): a load within the capacity
            assert 0.0 < abs(force) < capacity
        else:  # sliding: the Coulomb force, against the motion of the dolly on its MBC
            assert force * v_d > 0 and abs(force) == pytest.approx(capacity, rel=1e-6)
    seed_x, _ = steady_state(relaxed.seed(), u, guess)
    velocities = [6 * j + c for j in range(3) for c in (3, 4, 5)]
    np.testing.assert_allclose(x[velocities], seed_x[velocities], atol=1e-3)
