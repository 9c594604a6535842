"""Floor estimation from logged runs (chs_ocp.estimate, ``chs-ocp estimate``): parameters
recovered from simulated logs, their reported uncertainty against repeated noisy logs, what a
log cannot identify, and bad logs."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from estimate_logs import KEYS, ONE, ROOT, THREE, TRUE, simulated_log

from chs_ocp.estimate.fit import estimate
from chs_ocp.estimate.log import LogError, RunLog, load_log, log_from_result, pose_names
from chs_ocp.estimate.options import EstimationOptions
from chs_ocp.estimate.report import covariance
from chs_ocp.physics.chain_names import input_names
from chs_ocp.physics.model import load_model
from chs_ocp.runs.estimate import log_window
from chs_ocp.sim.integrators import SimOptions
from chs_ocp.sim.simulate import simulate


@pytest.fixture(scope="module")
def turn_log() -> RunLog:
    return simulated_log()


@pytest.fixture(scope="module")
def model():
    return load_model(ONE)


def test_free_floor_dynamics_equal_the_models_loaded_with_those_values():
    """ChainOptions.free_floor: the chain as a function of its floor keys is the model file's
    chain at the file's values and a model loaded with other values at those (3 MBCs, eqs.
    4.16-4.21 through the whole chain)."""
    model = load_model(THREE)
    keys = ("mu_y", "friction_angle_deg", "shear_modulus", "cohesion", "mu_x")
    free = model.with_options(free_floor=keys).dynamics()
    assert free.name_in() == ["x", "u", "floor"]
    rng = np.random.default_rng(3)
    x = model.initial_state(speed=0.4) + 0.01 * rng.standard_normal(model.nx)
    u = np.array([0.7, 0.4, 0.6, 0.5, 0.45, 0.65])
    terrain = model.params.terrain
    at_file = np.array([getattr(terrain, k) for k in keys])
    np.testing.assert_allclose(np.asarray(free(x, u, at_file)).ravel(),
                               np.asarray(model.dynamics()(x, u)).ravel(), rtol=0, atol=1e-10)
    other = np.array([0.7, 24.0, 0.04, 2000.0, 0.08])
    changed = load_model(THREE, {f"terrain.{k}": float(v) for k, v in zip(keys, other,
                                                                         strict=True)})
    np.testing.assert_allclose(np.asarray(free(x, u, other)).ravel(),
                               np.asarray(changed.dynamics()(x, u)).ravel(), rtol=0, atol=1e-10)


def test_a_floor_key_that_is_not_one_is_refused():
    model = load_model(ONE)
    with pytest.raises(ValueError, match="'mass' is not a floor key"):
        model.with_options(free_floor=("mass",))


NOISE_FREE = EstimationOptions(keys=KEYS, sigma_position=0.001, sigma_heading_deg=0.05,
                               stride=2, prior=False)
"""Options of the fits of the noise-free log: small declared noise, no prior."""


@pytest.fixture(scope="module")
def noise_free_fit(turn_log, model):
    """The RK4 fit of the noise-free log (the default for one MBC)."""
    return estimate(model, turn_log, NOISE_FREE)


def test_noise_free_log_gives_the_true_floor(noise_free_fit):
    """Without noise and without the prior the fit returns the floor that made the log, to
    1e-4 relative (the RK4 flow against CVODES' log is the only difference)."""
    est = noise_free_fit
    assert est.problem.method == "rk4"
    assert est.success, est.fit.status
    truth = np.array(list(TRUE.values()))
    np.testing.assert_allclose(est.values, truth, rtol=1e-4)
    assert np.all(np.abs(est.file_values - truth) / truth > 0.15)  # it did have to move
    assert est.identifiability.verdicts == ("identified",) * 3
    assert est.noise_ratio < 0.05  # residuals far below the declared noise: no noise


def test_collocation_gives_the_true_floor_and_the_shooting_fits_uncertainty(
        turn_log, model, noise_free_fit):
    """Radau collocation of the free-body DAE (4 points per sample) instead of RK4 shooting:
    the noise-free log's floor to 1e-4 relative, and standard errors as those of the RK4
    fit (two transcriptions of one least-squares problem)."""
    est = estimate(model, turn_log, dataclasses.replace(NOISE_FREE, integrator="collocation"))
    assert est.success, est.fit.status
    assert est.problem.method == "collocation" and est.problem.n_extra > 0
    truth = np.array(list(TRUE.values()))
    np.testing.assert_allclose(est.values, truth, rtol=1e-4)
    np.testing.assert_allclose(est.std, noise_free_fit.std, rtol=0.02)


@pytest.mark.slow
def test_a_three_mbc_log_gives_the_true_floor():
    """A 6 s log of the 3-MBC train, each MBC turning in turn: collocation (the default for a
    train) recovers the floor that made it to 1e-4 relative (the chain's pins and dollies
    between the MBCs, eqs. 4.30-4.51)."""
    plant = load_model(THREE, TRUE)
    dt, t_final = 0.1, 6.0
    t = np.arange(round(t_final / dt)) * dt
    u = np.full((t.size, 6), 0.5)
    for j, start in enumerate((2.0, 3.0, 4.0)):
        u[t >= start, 2 * j : 2 * j + 2] = [0.7, 0.35]
    result = simulate(plant, plant.initial_state(), u, t_final, dt=dt,
                      options=SimOptions(reltol=1e-10, abstol=1e-10))
    assert result.success
    options = EstimationOptions(keys=KEYS, sigma_position=0.001, sigma_heading_deg=0.05,
                                prior=False)
    est = estimate(load_model(THREE), log_from_result(result), options)
    assert est.success, est.fit.status
    assert est.problem.method == "collocation"
    np.testing.assert_allclose(est.values, np.array(list(TRUE.values())), rtol=1e-4)
    assert est.identifiability.verdicts == ("identified",) * 3


def test_straight_running_says_nothing_about_the_lateral_resistance(model):
    """On a straight run the lateral resistance of eqs. 4.19-4.21 never acts: mu_y is
    reported not identifiable, by name; the turn log identifies it."""
    log = simulated_log(straight=True, t_final=6.0)
    options = EstimationOptions(keys=("terrain.mu_y", "terrain.shear_modulus"), stride=2,
                                sigma_position=0.01, sigma_heading_deg=0.2)
    est = estimate(model, log, options)
    assert est.success
    assert est.identifiability.verdicts[0] == "not identifiable"
    assert not np.isfinite(est.identifiability.data_std[0])
    assert any(s.startswith("terrain.mu_y is not identifiable") and "says nothing" in s
               for s in est.identifiability.statements)
    assert est.values[0] == pytest.approx(est.file_values[0], abs=1e-6)  # the prior's value


def test_cohesion_and_friction_angle_trade_off_on_a_straight_run(model):
    """Thrust c A + W tan(phi) (eq. 4.16 under a uniform load): a straight run at constant
    load determines only a combination of cohesion and friction angle; the statement names
    both."""
    log = simulated_log(straight=True, t_final=6.0)
    options = EstimationOptions(keys=("terrain.cohesion", "terrain.friction_angle_deg"),
                                stride=2, sigma_position=0.01, sigma_heading_deg=0.2)
    est = estimate(model, log, options)
    assert est.success
    weakest = est.identifiability.directions[:, 0]  # of the smallest information
    assert est.identifiability.information[0] < 4.0 and np.all(np.abs(weakest) > 0.3)
    assert any("terrain.cohesion and terrain.friction_angle_deg are not separated" in s
               for s in est.identifiability.statements)


def test_covariance_equals_single_shooting_gauss_newton(turn_log, model):
    """The covariance read from the multiple-shooting KKT matrix equals (J^T J)^-1 of the
    same residuals as functions of the initial state and the parameters alone (single
    shooting, derivatives by CasADi through the flow): two computations of eq. (J^T J)^-1."""
    log = log_window(turn_log, "2:9")
    options = EstimationOptions(keys=KEYS, sigma_position=0.01, sigma_heading_deg=0.2,
                                stride=2)
    est = estimate(model, log, options)
    problem, fit = est.problem, est.fit
    z0, q = ca.MX.sym("z0", problem.nx), ca.MX.sym("q", problem.n_theta)
    z, nodes = z0, [z0]
    stride = problem.steps.shape[0]
    for k in range(problem.nodes.size - 1):
        z = problem.interval(z, problem.commands[:, k * stride : (k + 1) * stride],
                             problem.steps[:, k], q)
        nodes.append(z)
    w = ca.vertcat(*nodes, q)
    r = problem.residuals(w, problem.data)
    jac = np.asarray(ca.Function("j", [z0, q], [ca.jacobian(r, ca.vertcat(z0, q))])(
        fit.x[0] / problem.x_scales, fit.theta / problem.theta_scales), dtype=float)
    single = np.linalg.pinv(jac.T @ jac)[-problem.n_theta:, -problem.n_theta:]
    np.testing.assert_allclose(covariance(problem, fit), single, rtol=2e-3, atol=1e-9)


def _write_csv(log: RunLog, path: Path, drop: str | None = None, nan_row: int | None = None,
               swap: int | None = None) -> Path:
    names = ["t", *pose_names(log.n_mbc), *input_names(log.n_mbc)]
    u = np.vstack([log.u, log.u[-1]])
    data = np.column_stack([log.t, log.poses, u])
    if nan_row is not None:
        data[nan_row, 2] = np.nan
    if swap is not None:
        data[[swap, swap + 1], 0] = data[[swap + 1, swap], 0]
    keep = [k for k, n in enumerate(names) if n != drop]
    lines = [",".join(names[k] for k in keep)]
    lines += [",".join("" if np.isnan(v) else repr(float(v)) for v in row[keep]) for row in data]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_csv_log_reads_as_the_result_it_was_written_from(turn_log, tmp_path):
    log = load_log(_write_csv(turn_log, tmp_path / "log.csv"))
    np.testing.assert_array_equal(log.t, turn_log.t)
    np.testing.assert_array_equal(log.poses, turn_log.poses)
    np.testing.assert_array_equal(log.u, turn_log.u)


@pytest.mark.parametrize(("kind", "match"), [
    ("missing", r"log.csv: column 'Y_1': missing"),
    ("nan", r"log.csv: column 'Y_1': is not a finite number in row 6 \(t = 0.5 s\)"),
    ("order", r"log.csv: column 't': is not strictly increasing: row 5"),
])
def test_bad_csv_logs_name_the_column_and_row(turn_log, tmp_path, kind, match):
    path = _write_csv(turn_log, tmp_path / "log.csv", drop="Y_1" if kind == "missing" else None,
                      nan_row=5 if kind == "nan" else None, swap=3 if kind == "order" else None)
    with pytest.raises(LogError, match=match):
        load_log(path)


@pytest.mark.parametrize(("window", "match"), [
    ("0:40", r"--window '0:40' reaches outside the log: the log runs from t = 0 s to 12 s"),
    (":", r"--window ':' holds fewer than 3 samples|^$"),
    ("a:b", r"--window 'a:b': expected START:STOP in seconds"),
    ("5", r"--window '5': expected START:STOP in seconds"),
    ("6:6.1", r"--window '6:6.1' holds fewer than 3 samples"),
])
def test_a_bad_window_is_refused(turn_log, window, match):
    if window == ":":  # the whole log
        assert log_window(turn_log, window).t.size == turn_log.t.size
        return
    with pytest.raises(LogError, match=match):
        log_window(turn_log, window)


def test_a_result_directory_is_a_log(tmp_path):
    plant = load_model(ONE, TRUE)
    result = simulate(plant, plant.initial_state(), [0.6, 0.5], 2.0, dt=0.1)
    result.save(tmp_path / "run")
    for path in (tmp_path / "run", tmp_path / "run" / "result.npz"):
        log = load_log(path)
        np.testing.assert_array_equal(log.poses, result.x[:, :3])
        np.testing.assert_array_equal(log.u, result.u[:-1])


def test_pig_angles_of_a_wrapped_log_are_put_on_the_branch_of_the_mbc_behind(tmp_path):
    """A CSV wraps headings into (-pi, pi]: MBC 2 at 3.0 rad with its pig 0.3 rad off is
    logged -2.98 rad; theta_P (continuous with the MBC behind, kinematics.link_geometry)
    must come back as 3.3 rad."""
    names = ["t", *pose_names(2), *input_names(2), "theta_P_1", "e_D_2"]
    rows = [[0.1 * k, 0.0, 0.0, 3.0, -5.0, 0.0, 3.0, 0.5, 0.5, 0.5, 0.5,
             float(np.angle(np.exp(3.3j))), 1.0] for k in range(4)]
    path = tmp_path / "log.csv"
    path.write_text("\n".join([",".join(names), *(",".join(map(repr, r)) for r in rows)]))
    log = load_log(path)
    np.testing.assert_allclose(log.pig_angles[:, 0], 3.3, atol=1e-12)
    np.testing.assert_allclose(log.dollies[:, 0], 1.0)


def test_a_text_column_that_is_not_used_is_ignored(turn_log, tmp_path):
    path = _write_csv(turn_log, tmp_path / "log.csv")
    lines = path.read_text().splitlines()
    lines = [lines[0] + ",note"] + [line + ",ok" for line in lines[1:]]
    path.write_text("\ufeff" + "\n".join(lines))  # a byte-order mark, as spreadsheets write
    np.testing.assert_array_equal(load_log(path).poses, turn_log.poses)


def test_the_order_of_the_keys_does_not_matter(turn_log, model):
    window = log_window(turn_log, "2:6")
    forward = EstimationOptions(keys=KEYS, sigma_position=0.005, stride=2)
    backward = EstimationOptions(keys=KEYS[::-1], sigma_position=0.005, stride=2)
    a, b = estimate(model, window, forward), estimate(model, window, backward)
    np.testing.assert_allclose(a.values, b.values[::-1], rtol=1e-6)
    np.testing.assert_allclose(a.std, b.std[::-1], rtol=1e-6)


def _cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "chs_ocp.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


@pytest.mark.parametrize(("args", "match"), [
    (["--keys", "terrain.mu_y,mbc.mass"],
     "chs-ocp estimate --keys: 'mbc.mass' is not an estimable model key"),
    (["--keys", "terrain.mu_z"], "'terrain.mu_z' is not an estimable model key"),
    (["--window", "5:100"], "--window '5:100' reaches outside the log"),
    (["--model", str(THREE)], "column 'X_2': the log has 1 MBCs, the model file"),
    (["--stride", "100"], "--stride 100: the 119 samples fitted give 2 shooting nodes"),
])
def test_bad_estimate_options_are_one_line_errors(turn_log, tmp_path, args, match):
    csv = _write_csv(turn_log, tmp_path / "log.csv")
    model = [] if "--model" in args else ["--model", str(ONE)]
    done = _cli("estimate", str(csv), *model, "--out", str(tmp_path / "e"), *args)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert match in lines[-1] and not any("Traceback" in line for line in lines), done.stderr


def test_estimate_command_writes_the_estimate_and_a_model_file(turn_log, tmp_path):
    """``chs-ocp estimate`` on a window of a CSV log: estimate.json, a model file that loads
    with the estimated floor, the two figures, and the replay on the estimated floor (from
    the window's start, at the window's commands) far closer to the log than on the file's."""
    csv = _write_csv(turn_log, tmp_path / "log.csv")
    out = tmp_path / "estimate"
    done = _cli("estimate", str(csv), "--model", str(ONE), "--out", str(out),
                "--keys", "terrain.mu_y,terrain.shear_modulus", "--stride", "2",
                "--sigma-position", "0.005", "--window", "2:12", "--quiet")
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "estimate.json").read_text())
    assert summary["success"] and set(summary["keys"]) == {"terrain.mu_y",
                                                           "terrain.shear_modulus"}
    mu = summary["keys"]["terrain.mu_y"]
    assert mu["ci95"][0] < mu["value"] < mu["ci95"][1]
    assert summary["software"]["casadi"] == ca.__version__
    fitted = load_model(out / "model.toml")
    assert fitted.params.terrain.mu_y == pytest.approx(mu["value"], rel=1e-12)
    assert fitted.params.terrain.cohesion == load_model(ONE).params.terrain.cohesion
    errors = summary["replay_max_position_error_m"]
    assert errors["estimated_floor"] < 0.2 * errors["file_floor"]
    assert (out / "residuals.png").stat().st_size > 10_000
    assert (out / "replay.png").stat().st_size > 10_000
    assert "terrain.mu_y" in done.stdout
