"""Tests of chs_ocp.sim.simulate against analytic solutions, on small stand-in models."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from chs_ocp.sim.results import load_result
from chs_ocp.sim.simulate import DEFAULT_DT, Method, SimOptions, simulate

OMEGA, ZETA = 2.0, 0.1  # natural frequency [rad/s] and damping ratio of the oscillator
A_OSC = np.array([[0.0, 1.0], [-(OMEGA**2), -2.0 * ZETA * OMEGA]])
B_OSC = np.array([[0.0], [1.0]])
X0_OSC = np.array([1.0, 0.0])
ALL_METHODS = [m.value for m in Method]


@dataclass(frozen=True)
class StandInParams:
    """The ``params`` attribute of a model: name, source file and a JSON-able dict."""

    name: str
    values: dict = field(default_factory=dict)
    source: str = ""

    def to_dict(self) -> dict:
        return dict(self.values)


class StandInModel:
    """A model with the interface of ``chs_ocp`` models, built from SX expressions.

    ``rhs(x, u)`` gives xdot; ``outputs`` maps names to scalar expressions of (x, u);
    ``check`` (optional) becomes ``check_state``.
    """

    def __init__(
        self,
        state_names: tuple[str, ...],
        input_names: tuple[str, ...],
        rhs: Callable[[ca.SX, ca.SX], ca.SX],
        outputs: dict[str, Callable[[ca.SX, ca.SX], ca.SX]],
        name: str = "stand-in",
    ) -> None:
        self.state_names, self.input_names = state_names, input_names
        self.nx, self.nu = len(state_names), len(input_names)
        self.output_names = tuple(outputs)
        self.params = StandInParams(name, {"nx": self.nx, "nu": self.nu})
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        self._f = ca.Function("dynamics", [x, u], [rhs(x, u)], ["x", "u"], ["xdot"])
        self._h = ca.Function(
            "outputs",
            [x, u],
            [g(x, u) for g in outputs.values()],
            ["x", "u"],
            list(outputs),
        )

    def dynamics(self) -> ca.Function:
        return self._f

    def outputs(self) -> ca.Function:
        return self._h


class EventModel(StandInModel):
    """Stand-in with ``check_state``: the state is 'impossible' once x[0] < 0."""

    calls = 0

    def check_state(self, x: np.ndarray) -> str | None:
        self.calls += 1
        return "q became negative" if x[0] < 0 else None


def oscillator(cls: type[StandInModel] = StandInModel) -> StandInModel:
    """Damped oscillator q'' + 2 zeta omega q' + omega^2 q = u; outputs spring force, power."""
    return cls(
        ("q", "v"),
        ("u",),
        lambda x, u: ca.mtimes(ca.DM(A_OSC), x) + ca.mtimes(ca.DM(B_OSC), u),
        {"spring_force": lambda x, u: -(OMEGA**2) * x[0], "power": lambda x, u: x[1] * u[0]},
        name="oscillator",
    )


def integrator_1d() -> StandInModel:
    """xdot = u."""
    return StandInModel(("x",), ("u",), lambda x, u: u, {"rate": lambda x, u: u[0]})


def blow_up() -> StandInModel:
    """xdot = x^2: from x0 = 1 the solution 1 / (1 - t) escapes to infinity at t = 1."""
    return StandInModel(("x",), ("u",), lambda x, u: x**2 + 0 * u, {"x2": lambda x, u: x[0] ** 2})


def exact_oscillator(t: np.ndarray, u_rows: np.ndarray) -> np.ndarray:
    """Exact states (n, 2) at the grid ``t`` with input row k held on [t_k, t_{k+1})."""
    xs = [X0_OSC]
    for k in range(t.size - 1):
        aug = np.zeros((3, 3))
        aug[:2, :2], aug[:2, 2:] = A_OSC, B_OSC
        phi = expm(aug * (t[k + 1] - t[k]))
        xs.append(phi[:2, :2] @ xs[-1] + phi[:2, 2] * u_rows[k, 0])
    return np.array(xs)


def max_error(res, u_rows: np.ndarray | None = None) -> float:
    """Largest state error of an oscillator result against the exact solution."""
    rows = res.u if u_rows is None else u_rows
    return float(np.max(np.abs(res.x - exact_oscillator(res.t, rows))))


@pytest.mark.parametrize("method", ["cvodes", "idas"])
def test_adaptive_methods_match_analytic_solution_to_tolerance(method):
    # global error over 100 intervals (each a restart of the BDF method) stays within a few
    # hundred times the local tolerance, and follows the tolerance
    errors = {}
    for tol in (1e-4, 1e-8, 1e-10):
        res = simulate(
            oscillator(),
            X0_OSC,
            [0.3],
            5.0,
            method=method,
            options=SimOptions(reltol=tol, abstol=tol),
        )
        assert res.success, res.message
        assert res.t.shape == (101,) and res.x.shape == (101, 2)
        errors[tol] = max_error(res)
        assert errors[tol] < 300 * tol
    assert errors[1e-10] < errors[1e-8] < errors[1e-4]


def test_default_is_cvodes_and_accurate():
    res = simulate(oscillator(), X0_OSC, 0.3, 5.0)
    assert res.stats["method"] == "cvodes" and res.stats["dt"] == DEFAULT_DT
    assert max_error(res) < 3e-6


@pytest.mark.parametrize("method", ["rk4", "collocation"])
def test_fixed_step_defaults_are_accurate(method):
    res = simulate(oscillator(), X0_OSC, [0.3], 5.0, method=method)
    assert res.stats["substeps"] >= 1
    assert max_error(res) < 1e-6


def fixed_step_error(method: str, dt: float, substeps: int) -> float:
    res = simulate(
        oscillator(),
        X0_OSC,
        [0.3],
        4.0,
        dt=dt,
        method=method,
        options=SimOptions(substeps=substeps),
    )
    return float(np.max(np.abs(res.x[-1] - exact_oscillator(res.t, res.u)[-1])))


def test_rk4_is_fourth_order():
    # halving the step (by halving dt, or by doubling the substeps) divides the error by 2^4
    assert 14.0 < fixed_step_error("rk4", 0.2, 1) / fixed_step_error("rk4", 0.1, 1) < 18.0
    assert 14.0 < fixed_step_error("rk4", 0.2, 2) / fixed_step_error("rk4", 0.2, 4) < 18.0


def test_collocation_is_fifth_order():
    # Radau IIA with 3 points: order 2s - 1 = 5 at the step ends -> error ratio 2^5
    ratio = fixed_step_error("collocation", 0.4, 1) / fixed_step_error("collocation", 0.2, 1)
    assert 26.0 < ratio < 38.0


@pytest.mark.parametrize("method", ALL_METHODS)
def test_constant_array_and_callable_controls_agree(method):
    t_final, dt, u = 2.0, 0.1, np.array([0.7])
    runs = [
        simulate(oscillator(), X0_OSC, u, t_final, dt=dt, method=method),
        simulate(oscillator(), X0_OSC, np.tile(u, (20, 1)), t_final, dt=dt, method=method),
        simulate(oscillator(), X0_OSC, lambda t, x: u, t_final, dt=dt, method=method),
    ]
    for res in runs[1:]:
        np.testing.assert_array_equal(res.x, runs[0].x)
        np.testing.assert_array_equal(res.u, runs[0].u)
    assert [r.metadata["controls"] for r in runs] == ["constant", "array", "callable"]


@pytest.mark.parametrize("method", ["cvodes", "idas", "collocation"])
def test_piecewise_constant_array_matches_exact_discretisation(method):
    rng = np.random.default_rng(1)
    rows = rng.uniform(-1.0, 1.0, size=(40, 1))
    res = simulate(oscillator(), X0_OSC, rows, 2.0, dt=0.05, method=method)
    np.testing.assert_array_equal(res.u[:-1], rows)
    np.testing.assert_array_equal(res.u[-1], rows[-1])
    assert max_error(res, rows) < 1e-6
    # a time-varying input must not be confused with its mean
    mean = simulate(oscillator(), X0_OSC, rows.mean(axis=0), 2.0, dt=0.05, method=method)
    assert np.max(np.abs(mean.x - res.x)) > 1e-3


def test_callable_controller_closed_loop_decay():
    # xdot = u, u = -k x held over each dt: x_k = x0 (1 - k dt)^k exactly (ZOH); -> exp(-k t)
    gain, dt, x0 = 2.0, 0.01, 3.0
    seen = []

    def controller(t: float, x: np.ndarray) -> np.ndarray:
        seen.append(t)
        return -gain * x

    res = simulate(integrator_1d(), [x0], controller, 1.0, dt=dt)
    assert res.success
    k = np.arange(res.t.size)
    np.testing.assert_allclose(res.x[:, 0], x0 * (1 - gain * dt) ** k, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(res.x[:, 0], x0 * np.exp(-gain * res.t), rtol=0.03)
    np.testing.assert_allclose(res.u[:-1, 0], -gain * res.x[:-1, 0])
    np.testing.assert_allclose(seen, res.t[:-1])
    np.testing.assert_allclose(res.outputs["rate"], res.u[:, 0])


def test_time_grid_and_short_last_interval():
    assert simulate(integrator_1d(), [0.0], [1.0], 1.0, dt=0.1).t.size == 11  # 1.0/0.1 > 10
    res = simulate(oscillator(), X0_OSC, [0.3], 1.03, dt=0.1)
    assert res.t.size == 12 and res.t[-1] == 1.03
    np.testing.assert_allclose(np.diff(res.t)[:-1], 0.1)
    assert max_error(res) < 1e-6
    assert res.stats["n_steps"] == 11
    short = simulate(integrator_1d(), [0.0], [2.0], 0.02, dt=0.05)  # dt > t_final
    np.testing.assert_allclose(short.t, [0.0, 0.02])
    np.testing.assert_allclose(short.x[:, 0], [0.0, 0.04], atol=1e-12)


def test_outputs_evaluated_on_the_trajectory():
    rows = np.linspace(-1.0, 1.0, 30).reshape(30, 1)
    res = simulate(oscillator(), X0_OSC, rows, 1.5)
    assert res.u.shape == (31, 1) and res.u[-1, 0] == rows[-1, 0]
    assert set(res.outputs) == {"spring_force", "power"}
    np.testing.assert_allclose(res.outputs["spring_force"], -(OMEGA**2) * res.x[:, 0])
    np.testing.assert_allclose(res.outputs["power"], res.x[:, 1] * res.u[:, 0])
    assert res.state_names == ("q", "v") and res.input_names == ("u",)
    np.testing.assert_array_equal(res.state("v"), res.x[:, 1])


def test_check_state_event_stops_at_first_impossible_state():
    model = oscillator(EventModel)
    res = simulate(model, X0_OSC, [0.0], 5.0, dt=0.05)
    assert not res.success
    assert res.message == "q became negative"
    assert res.stats["stop_reason"] == "event"
    assert res.x[-1, 0] < 0 and np.all(res.x[:-1, 0] >= 0)
    # first zero crossing of q = e^{-zeta w t}(cos wd t + ...) at wd t = pi - atan(wd / (zeta w))
    wd = OMEGA * math.sqrt(1 - ZETA**2)
    crossing = (math.pi - math.atan(wd / (ZETA * OMEGA))) / wd
    assert res.t[-2] < crossing <= res.t[-1] < crossing + 0.05
    assert model.calls == res.t.size  # x0 and every computed state, nothing beyond
    np.testing.assert_allclose(res.x, exact_oscillator(res.t, res.u), atol=1e-6)


def test_impossible_initial_state_is_rejected():
    with pytest.raises(ValueError, match="x0 is not a possible state: q became negative"):
        simulate(oscillator(EventModel), [-1.0, 0.0], [0.0], 1.0)


@pytest.mark.parametrize("method", ["cvodes", "idas", "collocation"])
def test_solver_failure_keeps_trajectory(method):
    res = simulate(blow_up(), [1.0], [0.0], 2.0, dt=0.05, method=method)
    assert not res.success
    assert res.stats["stop_reason"] == "solver_failure"
    assert f"{method} failed on the interval [0.95, 1] s" in res.message
    assert res.stats["solver_error"]
    assert res.t[-1] == pytest.approx(0.95)
    np.testing.assert_allclose(res.x[:, 0], 1.0 / (1.0 - res.t), rtol=1e-3)
    assert res.u.shape == (res.t.size, 1)


def test_non_finite_state_stops_fixed_step_method():
    res = simulate(
        blow_up(), [1.0], [0.0], 2.0, dt=0.05, method="rk4", options=SimOptions(substeps=4)
    )
    assert not res.success and res.stats["stop_reason"] == "non_finite_state"
    assert "non-finite state" in res.message
    assert np.all(np.isfinite(res.x)) and 0.9 < res.t[-1] < 1.5


def test_non_finite_controller_input_stops():
    res = simulate(integrator_1d(), [0.0], lambda t, x: [np.nan] if t >= 0.5 else [1.0], 1.0)
    assert not res.success and res.stats["stop_reason"] == "non_finite_control"
    assert "t = 0.5 s" in res.message
    assert res.t[-1] == pytest.approx(0.5) and res.x[-1, 0] == pytest.approx(0.5)


def test_keyboard_interrupt_returns_partial_result(tmp_path):
    def controller(t: float, x: np.ndarray) -> np.ndarray:
        if t >= 0.5 - 1e-12:
            raise KeyboardInterrupt
        return np.array([1.0])

    res = simulate(integrator_1d(), [0.0], controller, 2.0, dt=0.1)
    assert not res.success and res.message == "interrupted"
    assert res.t[-1] == pytest.approx(0.5) and res.x[-1, 0] == pytest.approx(0.5)
    assert res.u.shape == (6, 1)
    again = load_result(res.save(tmp_path / "run"))
    assert again.message == "interrupted"
    np.testing.assert_array_equal(again.x, res.x)


def test_progress_and_stats():
    calls = []
    res = simulate(
        oscillator(), X0_OSC, [0.3], 1.0, dt=0.25, progress=lambda *args: calls.append(args)
    )
    assert calls == [(1, 0.25, 1.0), (2, 0.5, 1.0), (3, 0.75, 1.0), (4, 1.0, 1.0)]
    stats = res.stats
    assert stats["n_steps"] == stats["n_intervals"] == 4 and stats["stop_reason"] == "completed"
    assert stats["reltol"] == 1e-8 and stats["abstol"] == 1e-8 and stats["substeps"] is None
    assert stats["wall_time_s"] > 0 and stats["integrator"]["nsteps"] > 0
    assert stats["real_time_factor"] == pytest.approx(1.0 / stats["wall_time_s"])
    assert res.metadata["model_name"] == "oscillator" and res.metadata["model"]["nx"] == 2
    json.dumps(res.stats, allow_nan=False)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"x0": [1.0, 2.0, 3.0]}, "x0 must have shape"),
        ({"x0": [[1.0, 2.0], [3.0, 4.0]]}, "x0 must have shape"),
        ({"x0": [np.nan, 0.0]}, "x0 must be finite"),
        ({"x0": "ab"}, "x0 must be a numeric vector"),
        ({"controls": [1.0, 2.0]}, r"controls must have shape \(1,\)"),
        ({"controls": np.zeros((11, 1))}, r"controls must have shape .*\(10, 1\)"),
        ({"controls": [np.inf]}, "controls must be finite"),
        ({"controls": lambda t, x: [1.0, 2.0]}, "returned by controls"),
        ({"t_final": 0.0}, "t_final must be a positive"),
        ({"t_final": -1.0}, "t_final must be a positive"),
        ({"t_final": math.nan}, "t_final must be a positive"),
        ({"dt": 0.0}, "dt must be a positive"),
        ({"dt": -0.1}, "dt must be a positive"),
        ({"method": "euler"}, "method must be one of"),
        ({"options": {"reltol": 1e-6}}, "options must be a SimOptions"),
        ({"progress": 3}, "progress must be a callable"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, match):
    args = {"x0": X0_OSC, "controls": [0.0], "t_final": 1.0, "dt": 0.1} | kwargs
    with pytest.raises(ValueError, match=match):
        simulate(oscillator(), **args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"reltol": 0.0}, "reltol"),
        ({"abstol": -1.0}, "abstol"),
        ({"substeps": 0}, "substeps"),
        ({"substeps": 2.5}, "substeps"),
        ({"max_num_steps": 0}, "max_num_steps"),
    ],
)
def test_bad_options_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SimOptions(**kwargs)


@pytest.mark.parametrize("formulation", ["seed", "relaxed"])
def test_default_rk4_step_follows_the_stiffness_of_the_train(formulation):
    """3-MBC train, MBC 1 starting into a left turn. The seed's formulation with
    dolly_velocity 1e-4 m/s near rest (dolly stick mode ~ -4e3 1/s): the default rk4 step
    comes from the spectral radius at the start. The relaxed one has no mode faster than
    ~100 1/s (tests/test_relaxed.py): 2 / rho is beyond the 2.5 ms cap, which sets the step.
    Either way the run stays on a tight cvodes run."""
    from chs_ocp import load_model
    from chs_ocp.sim.simulate import spectral_radius

    model = load_model("models/chs_3mbc.toml", overrides={"formulation.name": formulation})
    x0 = model.initial_state(speed=0.5)
    u = np.array([0.6, 0.5, 0.5, 0.5, 0.5, 0.5])  # MBC 1 starts turning left
    rho = spectral_radius(model.dynamics(), x0, u)
    rk4 = simulate(model, x0, u, 1.5, method="rk4")
    ref = simulate(model, x0, u, 1.5, options=SimOptions(reltol=1e-10, abstol=1e-10))
    assert rk4.success and ref.success
    if model.relaxed:
        assert 10.0 < rho < 150.0 and 2.0 / rho > 2.5e-3
        assert rk4.stats["step_s"] == pytest.approx(2.5e-3) and rk4.stats["substeps"] == 20
    else:
        assert 1e3 < rho < 1e5
        assert rk4.stats["step_s"] <= 2.0 / rho and rk4.stats["substeps"] > 20
    positions = [i for i, name in enumerate(model.state_names) if name[0] in "XY"]
    assert np.max(np.abs(rk4.x[:, positions] - ref.x[:, positions])) < 1e-4
    assert rk4.metadata["model_options"] == {**rk4.metadata["model_options"],
                                             "tail_rail": [0.0, 0.0, 0.0], "exact": False}


def test_spectral_radius_of_the_oscillator():
    assert spectral_radius_of(oscillator()) == pytest.approx(OMEGA)


def spectral_radius_of(model) -> float:
    from chs_ocp.sim.simulate import spectral_radius

    return spectral_radius(model.dynamics(), X0_OSC, np.array([0.3]))
