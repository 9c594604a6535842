"""Compiled code, cached (:mod:`chs_ocp.sim.codegen`): the same values as CasADi's virtual
machine, reused without the compiler, safe under concurrent processes, and the fallbacks (a
temporary directory for an unwritable cache, the VM without a compiler).

Every test uses a temporary cache directory (never the user's). Compiling the 3-MBC
dynamics with its forward derivative takes 6-10 s here, so it is compiled once per module.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import chs_ocp
from chs_ocp.sim import codegen
from chs_ocp.sim.codegen import CACHE_ENV, CodegenWarning, CompileError, compiled
from chs_ocp.sim.simulate import SimOptions, simulate

ROOT = Path(__file__).resolve().parents[1]
ONE = chs_ocp.load_model(ROOT / "models" / "mbc_coal_dust.toml")
TRAIN = chs_ocp.load_model(ROOT / "models" / "chs_3mbc.toml")

needs_compiler = pytest.mark.skipif(codegen.find_compiler() is None and not os.environ.get("CI"),
                                    reason="no C compiler on PATH")


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory) -> Path:
    """One cache for the tests that only need compiled functions (each model compiled once)."""
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(autouse=True)
def private_cache(monkeypatch, shared_cache):
    """Never the user's cache; warnings of every test shown afresh."""
    monkeypatch.setenv(CACHE_ENV, str(shared_cache))
    codegen._warn_once.cache_clear()
    yield
    codegen._warn_once.cache_clear()


def random_points(model, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """States (nx, n) about a moving straight train and track speeds (nu, n)."""
    rng = np.random.default_rng(seed)
    x = model.initial_state(speed=0.5)[:, None] + rng.normal(scale=0.05, size=(model.nx, n))
    u = rng.uniform(-1.0, 1.0, size=(model.nu, n))
    return x, u


def max_relative_difference(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


@needs_compiler
@pytest.mark.parametrize("model", [ONE, TRAIN], ids=["one_mbc", "train"])
def test_compiled_dynamics_equal_the_virtual_machine(model):
    """Values to 1e-12 on random inputs; the same name, inputs, outputs and sparsity; and the
    Jacobian (from the compiled forward derivative) equal to CasADi's."""
    f = model.dynamics()
    g = compiled(f)
    assert g.is_a("External")
    assert (g.name(), g.name_in(), g.name_out()) == (f.name(), f.name_in(), f.name_out())
    for i in range(f.n_in()):
        assert g.sparsity_in(i) == f.sparsity_in(i)
    assert g.sparsity_out(0) == f.sparsity_out(0)
    x, u = random_points(model, 40)
    n = x.shape[1]
    assert max_relative_difference(g.map(n)(x, u), f.map(n)(x, u)) < 1e-12

    xs, us = ca.MX.sym("x", model.nx), ca.MX.sym("u", model.nu)
    jac = [ca.Function("j", [xs, us], [ca.jacobian(h(xs, us), xs)]) for h in (g, f)]
    for k in range(3):
        assert max_relative_difference(jac[0](x[:, k], u[:, k]),
                                       jac[1](x[:, k], u[:, k])) < 1e-10


@needs_compiler
def test_a_second_call_loads_from_the_cache_without_the_compiler(monkeypatch, tmp_path):
    f = ONE.dynamics()
    compiled(f, cache_dir=tmp_path)
    libraries = list(tmp_path.glob("*/dynamics.so"))
    assert len(libraries) == 1

    def no_compiling(*args, **kwargs):
        raise AssertionError("the compiler was invoked on a cache hit")

    directory = codegen.cache_directory
    monkeypatch.setattr(codegen, "_build", no_compiling)
    monkeypatch.setattr(codegen, "cache_directory", no_compiling)  # a hit writes nothing
    g = compiled(f, cache_dir=tmp_path)
    x, u = random_points(ONE, 5)
    assert max_relative_difference(g.map(5)(x, u), f.map(5)(x, u)) < 1e-12
    # other flags are another entry (the key hashes them): that one must be built
    monkeypatch.setattr(codegen, "cache_directory", directory)
    with pytest.raises(AssertionError, match="compiler was invoked"):
        compiled(f, cache_dir=tmp_path, flags=("-O0",))


def _compile_in_child(cache: str, barrier, queue) -> None:
    """Child process: wait for the other one, then compile the one-MBC dynamics."""
    built = []
    logging.getLogger(codegen.__name__).addFilter(
        lambda record: built.append(record.getMessage()) or True)
    logging.getLogger(codegen.__name__).setLevel(logging.INFO)
    model = chs_ocp.load_model(ROOT / "models" / "mbc_coal_dust.toml")
    barrier.wait(timeout=120)
    g = codegen.compiled(model.dynamics(), cache_dir=cache)
    x, u = random_points(model, 5)
    queue.put((bool(g.is_a("External")), np.asarray(g.map(5)(x, u)).tolist(),
               any(m.startswith("compiling") for m in built)))


@needs_compiler
@pytest.mark.timeout(240)
def test_two_processes_compiling_at_once_both_succeed(tmp_path):
    """Both start compiling at the same moment (a barrier); both load a working library,
    one library is left in the entry and no build directory."""
    context = multiprocessing.get_context("spawn")
    barrier, queue = context.Barrier(2), context.Queue()
    children = [context.Process(target=_compile_in_child, args=(str(tmp_path), barrier, queue))
                for _ in range(2)]
    for child in children:
        child.start()
    results = [queue.get(timeout=200) for _ in children]
    for child in children:
        child.join(timeout=60)
        assert child.exitcode == 0
    x, u = random_points(ONE, 5)
    expected = ONE.dynamics().map(5)(x, u)
    for external, values, _ in results:
        assert external and max_relative_difference(values, expected) < 1e-12
    assert any(built for *_, built in results)  # (here, both usually compile)
    entries = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert len(entries) == 1
    assert sorted(p.name for p in entries[0].iterdir()) == ["dynamics.so"]


@needs_compiler
def test_an_unwritable_cache_falls_back_to_a_temporary_directory(monkeypatch, tmp_path):
    """A cache path under a regular file cannot be created (even by root): one warning
    naming the directory and the variable, and the function is still compiled."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv(CACHE_ENV, str(blocker / "cache"))
    with pytest.warns(CodegenWarning) as seen:
        g = compiled(ONE.dynamics())
        compiled(ONE.dynamics())  # once only
    messages = [str(w.message) for w in seen if issubclass(w.category, CodegenWarning)]
    assert len(messages) == 1 and "\n" not in messages[0]
    assert str(blocker / "cache") in messages[0] and CACHE_ENV in messages[0]
    assert g.is_a("External")
    assert codegen.cache_directory() == codegen._temporary_directory()


def test_without_a_compiler_the_virtual_machine_runs(monkeypatch):
    """One warning per process; the function itself is returned and simulations run."""
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(codegen.shutil, "which", lambda name: None)
    f = ONE.dynamics()
    with pytest.warns(CodegenWarning, match="no C compiler") as seen:
        res = simulate(ONE, ONE.initial_state(speed=0.5), [0.5, 0.5], 0.5)
        assert compiled(f) is f
    assert len([w for w in seen if issubclass(w.category, CodegenWarning)]) == 1
    assert res.success and res.stats["compiled"] is False


def test_a_failing_compiler_is_an_error_and_the_simulator_falls_back(monkeypatch, tmp_path):
    """``CC`` is honoured: a compiler that fails raises CompileError from ``compiled``; the
    simulator warns and runs in the VM."""
    if shutil.which("false") is None:
        pytest.skip("no 'false' program")
    monkeypatch.setenv("CC", "false")
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    assert codegen.find_compiler()[0] == shutil.which("false")
    with pytest.raises(CompileError, match="failed on dynamics"):
        compiled(ONE.dynamics())
    with pytest.warns(CodegenWarning, match="virtual machine"):
        res = simulate(ONE, ONE.initial_state(speed=0.5), [0.5, 0.5], 0.5)
    assert res.success and res.stats["compiled"] is False
    assert not list(tmp_path.glob("*/*.so"))


@needs_compiler
def test_the_cache_variable_is_honoured(monkeypatch, tmp_path):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "mine"))
    compiled(ONE.dynamics())
    assert len(list((tmp_path / "mine").glob("*/dynamics.so"))) == 1
    monkeypatch.delenv(CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert codegen.cache_directory() == tmp_path / "xdg" / "chs-ocp"


@needs_compiler
@pytest.mark.parametrize("method", ["cvodes", "rk4"])
def test_compiled_and_virtual_machine_simulations_agree(method):
    """The 3-MBC train in a turn: the same trajectory compiled or not (rk4 to rounding,
    cvodes to far below its tolerance)."""
    t = np.arange(40) * 0.05
    controls = np.tile(np.column_stack([np.where(t >= 1.0, 0.52, 0.5),
                                        np.where(t >= 1.0, 0.48, 0.5)]), (1, TRAIN.n_mbc))
    x0 = TRAIN.initial_state(speed=0.5)
    runs = [simulate(TRAIN, x0, controls, 2.0, method=method,
                     options=SimOptions(compile=mode, substeps=10))
            for mode in ("never", "auto")]
    assert [r.stats["compiled"] for r in runs] == [False, True]
    assert all(r.success for r in runs)
    np.testing.assert_allclose(runs[1].x, runs[0].x, rtol=0, atol=1e-12 if method == "rk4"
                               else 1e-9)


@needs_compiler
@pytest.mark.parametrize("plugin", ["ipopt", "sqpmethod"])
def test_compiled_nlpsol_solves_as_the_virtual_machine(plugin, tmp_path):
    """A small parametric NLP: the same solution with compiled derivative functions."""
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    nlp = {"x": x, "p": p, "f": ca.sumsqr(x - p[0]) + ca.sin(x[1] * p[1]),
           "g": ca.vertcat(x[0] * x[1] - p[1], x[2] ** 2)}
    opts = ({"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}} if plugin == "ipopt"
            else {"qpsol": "qrqp", "print_time": False, "print_header": False,
                  "print_iteration": False, "print_status": False,
                  "qpsol_options": {"print_iter": False, "print_header": False,
                                    "print_info": False}})
    args = {"x0": [0.5, 0.5, 0.5], "p": [1.0, 2.0], "lbg": [0.0, 0.0], "ubg": [0.0, 4.0]}
    plain = ca.nlpsol("s", plugin, nlp, opts)(**args)
    solver = codegen.compiled_nlpsol("s", plugin, nlp, opts, cache_dir=tmp_path)
    fast = solver(**args)
    assert solver.get_function("nlp_hess_l").is_a("External")
    np.testing.assert_allclose(np.asarray(fast["x"]), np.asarray(plain["x"]), atol=1e-10)
