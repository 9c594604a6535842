"""Linearization: exact Jacobians, small-step agreement with the nonlinear model, structure."""

from __future__ import annotations

import math
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.io

from chs_ocp.config.params import GRAVITY
from chs_ocp.control.feedback import feedback_model
from chs_ocp.control.linearize import (
    controllability,
    discretize,
    frenet_state,
    linearize,
    load_linear_model,
    path_error_model,
    path_states,
    save_linear_model,
    stability,
)
from chs_ocp.control.trim import trim
from chs_ocp.physics.model import load_model
from chs_ocp.sim.simulate import SimOptions, simulate

MODELS = Path(__file__).resolve().parents[1] / "models"
ONE = load_model(MODELS / "mbc_coal_dust.toml")  # the relaxed formulation (the files' default)
CHAIN = load_model(MODELS / "chs_3mbc.toml")
SEED_CHAIN = CHAIN.seed()  # the seed's formulation: 6N states


def central_differences(fn, x, u, h=1e-7):
    """Central-difference Jacobians of ``fn(x, u)`` in x and u (relative steps).

    The step is small because the dolly friction is smoothed at 1e-4 m/s: the truncation
    error grows like (step / 1e-4 m/s)^2.
    """
    def column(k, vec, which):
        step = h * max(1.0, abs(vec[k]))
        plus, minus = vec.copy(), vec.copy()
        plus[k] += step
        minus[k] -= step
        args = (plus, u) if which == "x" else (x, plus)
        args_m = (minus, u) if which == "x" else (x, minus)
        return (np.asarray(fn(*args)).ravel() - np.asarray(fn(*args_m)).ravel()) / (2 * step)
    a = np.column_stack([column(k, x, "x") for k in range(x.size)])
    b = np.column_stack([column(k, u, "u") for k in range(u.size)])
    return a, b


def operating_points(model, rng):
    """Two trims and two random nearby states of the model (a relaxed model's extra states
    perturbed by a tenth of their scales: bristles inside their elastic range)."""
    points = [tuple(trim(model, 0.5)), tuple(trim(model, 0.5, 25.0))]
    scales = np.concatenate([np.tile([0.05, 0.05, 0.02, 0.05, 0.02, 0.02], model.n_mbc),
                             0.1 * model.state_scales()[model.n_plant:]])
    for _ in range(2):
        x, u = points[1]
        dx = rng.normal(0.0, 1.0, model.nx) * scales
        points.append((x + dx, u + rng.normal(0.0, 0.05, model.nu)))
    return points


@pytest.mark.parametrize("model", [ONE, CHAIN, SEED_CHAIN], ids=["one", "chain", "chain-seed"])
def test_jacobians_match_central_differences(model):
    """A and B (CasADi, exact) match central differences to 1e-6, relative to their norm."""
    rng = np.random.default_rng(1)
    f = model.dynamics()
    for x, u in operating_points(model, rng):
        sys = linearize(model, x, u)
        a_fd, b_fd = central_differences(f, np.asarray(x, float), np.asarray(u, float))
        for exact, approx in ((sys.A, a_fd), (sys.B, b_fd)):
            assert np.linalg.norm(exact - approx) <= 1e-6 * np.linalg.norm(exact)
        np.testing.assert_array_equal(sys.C, np.eye(model.nx))
    assert sys.state_labels == list(model.state_names)
    assert sys.input_labels == list(model.input_names)


def test_named_and_path_outputs():
    """Named model outputs and path errors as outputs, with their labels."""
    tr = trim(ONE, 0.5, 25.0)
    sys = linearize(ONE, tr.x, tr.u, outputs=["M_r_1", "ey_1", "theta_1"], path=tr.path)
    assert sys.output_labels == ["M_r_1", "ey_1", "theta_1"]
    # lateral offset of a circle through the origin along +x: d(ey)/dY = 1 at the start
    assert sys.C[1, 1] == pytest.approx(1.0, abs=1e-9)
    with pytest.raises(ValueError, match="unknown outputs"):
        linearize(ONE, tr.x, tr.u, outputs=["nope"])


def test_small_steps_error_shrinks_quadratically():
    """Linear vs nonlinear response to a track-speed-difference step: halve it, error / 4."""
    tr = trim(ONE, 0.5, 10.0)
    full = path_error_model(ONE, tr, outputs=path_states(ONE))
    t = np.linspace(0.0, 3.0, 61)
    errors = []
    for size in (0.02, 0.01, 0.005):
        du = size * np.array([0.5, -0.5])
        res = simulate(ONE, tr.x, tr.u + du, t[-1], dt=t[1],
                       options=SimOptions(reltol=1e-11, abstol=1e-12))
        z = np.array([frenet_state(ONE, tr.path, x) for x in res.x])
        z[:, 0] -= tr.speed * t  # the trim's own along-track motion
        dz = z - frenet_state(ONE, tr.path, tr.x)
        lin = control.forced_response(full, t, np.tile(du, (t.size, 1)).T).outputs.T
        errors.append(np.max(np.abs(dz - lin)))
        assert np.max(np.abs(dz - lin)) < 0.05 * np.max(np.abs(dz))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(3.4 < r < 4.6 for r in ratios), ratios


@pytest.mark.parametrize("model", [ONE, CHAIN, SEED_CHAIN], ids=["one", "chain", "chain-seed"])
def test_path_model_at_trim(model):
    """At a trim the path coordinates move only along the path; s_1 is a pure output.

    Controllable, except for the relaxed train's dollies: sticking, ``dz_k/dt = v_D_k =
    de_D_k/dt``, so ``z_k - e_D_k`` is invariant, a left null vector of ``[A, B]`` per dolly
    (uncontrollable modes at 0); the feedback model without them is controllable.
    """
    tr = trim(model, 0.5, -25.0)
    sys = path_error_model(model, tr)
    assert sys.output_labels[:2] == ["ey_1", "epsi_1"]
    assert sys.state_labels == list(path_states(model))
    np.testing.assert_allclose(sys.A[:, 0], 0.0, atol=1e-9)
    report = controllability(sys)
    assert report["gramian_eigenvalues"] is None  # integrators: A is not Hurwitz
    invariants = model.n_mbc - 1 if model.relaxed else 0
    singular = np.linalg.svd(np.hstack([sys.A, sys.B]), compute_uv=False)
    assert np.sum(singular < 1e-12 * singular[0]) == invariants
    assert all(abs(complex(*mode)) < 1e-8 for mode in report["uncontrollable"])
    if invariants == 0:
        assert report["rank"] == model.nx and report["uncontrollable"] == []
    else:
        feedback = feedback_model(model, tr, free_dollies=False)
        assert controllability(feedback)["rank"] == feedback.nstates == model.nx - model.n_mbc


def test_controllability_detects_an_uncontrollable_mode():
    """PBH: a decoupled integrator without input is reported; a stable pair has a Gramian."""
    sys = control.ss([[-1.0, 0.0], [0.0, 0.0]], [[1.0], [0.0]], np.eye(2), 0)
    report = controllability(sys)
    assert report["rank"] == 1 and report["uncontrollable"] == [[0.0, 0.0]]
    stable = controllability(control.ss([[-2.0]], [[2.0]], [[1.0]], 0))
    assert stable["gramian_eigenvalues"] == pytest.approx([1.0])  # 4 / (2 * 2)
    poles = stability(control.ss([[-1.0, 2.0], [-2.0, -1.0]], [[1.0], [0.0]], np.eye(2), 0))
    assert poles["stable"] and poles["damping"] == pytest.approx([1 / math.sqrt(5)] * 2)


def test_controllability_counts_repeated_eigenvalues_once():
    """PBH with repeated eigenvalues: the uncontrollable modes at a distinct eigenvalue are
    ``n - rank [A - lambda I, B]`` (not one per copy of the eigenvalue).

    - two integrators without input and one with: rank 1 (2 lost at 0);
    - ``diag(-1, -1, -2)``, the input reaching one of the -1 directions and -2: rank 2 (one
      combination of the repeated pair is uncontrollable, the other is not);
    - the relaxed train's straight path model: exactly one loss per dolly (``z - e_D``), 30 of
      32 (the old per-copy count gave 23).
    """
    three = controllability(control.ss(np.zeros((3, 3)), [[0.0], [0.0], [1.0]], np.eye(3), 0))
    assert three["rank"] == 1 and three["uncontrollable"] == [[0.0, 0.0]] * 2
    pair = controllability(control.ss(np.diag([-1.0, -1.0, -2.0]), [[1.0], [0.0], [1.0]],
                                      np.eye(3), 0))
    assert pair["rank"] == 2 and pair["uncontrollable"] == [[-1.0, 0.0]]
    assert pair["gramian_eigenvalues"] is not None
    sys = path_error_model(CHAIN, trim(CHAIN, 0.5))
    assert CHAIN.relaxed
    assert controllability(sys)["rank"] == CHAIN.nx - (CHAIN.n_mbc - 1)


def test_yaw_damping_scales_as_one_over_eps():
    """Near-straight caveat: d(M_r)/d(omega) = -mu_y W l^2 / (12 eps) at straight running.

    Seed formulation: the yaw-damping entry A[omega, omega] is that over the yaw inertia plus
    a track-slip part that does not depend on eps, so its smoothing part (and the yaw pole)
    scales as 1/eps. Relaxed formulation: the same slope, of the turning moment in the
    filtered yaw rate ``wf`` (the lateral compliance in series), none in ``omega`` itself.
    """
    mbc, terrain = ONE.params.mbcs[0], ONE.params.terrain
    coulomb = terrain.mu_y * mbc.mass * GRAVITY * mbc.track_length**2 / 12.0
    slip_parts, entries = [], []
    for eps in (0.03, 0.015, 0.0075):
        relaxed = load_model(MODELS / "mbc_coal_dust.toml",
                             overrides={"smoothing.velocity": eps})
        x, u = trim(relaxed, 0.5)
        sys = linearize(relaxed, x, u, outputs=["M_r_1"])
        assert sys.C[0, 5] == 0.0
        assert sys.C[0, relaxed.state_names.index("wf_1")] * eps == pytest.approx(-coulomb,
                                                                                  rel=1e-6)
        model = relaxed.seed()
        x, u = trim(model, 0.5)
        sys = linearize(model, x, u, outputs=["M_r_1"])
        dmr = sys.C[0, 5]
        assert dmr * eps == pytest.approx(-coulomb, rel=1e-6)
        entries.append(sys.A[5, 5])
        slip_parts.append(sys.A[5, 5] - dmr / mbc.yaw_inertia)
    # the slip part depends on eps only through the regularized slip, ~ (eps / V_t)^2
    np.testing.assert_allclose(slip_parts, slip_parts[-1], rtol=5e-3)
    slope, _ = np.polyfit(1.0 / np.array([0.03, 0.015, 0.0075]), entries, 1)
    assert slope == pytest.approx(-coulomb / mbc.yaw_inertia, rel=1e-2)  # A = a/eps + b


def test_discretize_and_save_load(tmp_path):
    """ZOH keeps the labels; .mat and JSON hold the matrices, labels and trim."""
    tr = trim(ONE, 0.5, 25.0)
    sys = path_error_model(ONE, tr)
    sysd = discretize(sys, 0.05)
    assert sysd.dt == 0.05 and sysd.state_labels == sys.state_labels
    np.testing.assert_allclose(sysd.A, __import__("scipy").linalg.expm(sys.A * 0.05),
                               rtol=1e-8, atol=1e-12)
    mat, js = save_linear_model(sysd, tmp_path / "lin", frenet_state(ONE, tr.path, tr.x), tr.u,
                                {"trim": tr.to_dict()})
    data = scipy.io.loadmat(mat)
    np.testing.assert_array_equal(data["A"], sysd.A)
    assert float(data["dt"].squeeze()) == 0.05
    assert [str(v[0]) for v in data["state_names"].ravel()] == sysd.state_labels
    back, record = load_linear_model(js)
    np.testing.assert_array_equal(back.B, sysd.B)
    assert back.output_labels == sysd.output_labels and back.dt == 0.05
    assert record["metadata"]["trim"]["radius_m"] == 25.0
