"""The integration methods of the simulator: CasADi integrators over one output interval.

:func:`build_integrator` integrates one interval in the normalised time ``s in [0, 1]`` with
the interval length ``h`` as parameter, ``dx/ds = h f(x, u)``, so that the same integrator
Function serves every interval, including a shorter last one.

Methods (:class:`Method`):

``"cvodes"`` (default)
    SUNDIALS CVODES, adaptive variable-order BDF with Newton iterations: stiff-capable and
    accurate to ``reltol``/``abstol``. The default choice.
``"idas"``
    SUNDIALS IDAS, adaptive BDF for the same ODE (an independent check of CVODES).
``"rk4"``
    Classical fixed-step Runge-Kutta of order 4 (CasADi plugin ``rk``), ``substeps`` steps per
    interval. Cheap and deterministic; only for non-stiff models or small steps. By default
    (``SimOptions.substeps`` None) the step is chosen from the stiffness at the start: the
    spectral radius ``rho`` of the Jacobian ``df/dx`` at ``(x0, u(0))`` gives
    ``h = min(2 / rho, 2.5 ms)`` (RK4 is stable on the negative real axis up to
    ``h |lambda| = 2.79``; at ``2 / rho`` the stiffest mode is also damped accurately). A train
    near rest with the dolly scale ``dolly_velocity = 1e-4 m/s`` has a dolly stick mode near
    ``-4e3 1/s``, hence steps of about 0.5 ms; a model that becomes stiffer later in the run
    needs ``substeps`` set explicitly, or cvodes.
``"collocation"``
    Fixed-step implicit Radau IIA collocation of degree 3 (order 5, L-stable; CasADi plugin
    ``collocation``), ``substeps`` steps per interval. Suited to the stiff smoothed friction
    at a fixed cost per step.

Compiled code (``SimOptions.compile``): ``"auto"`` (default) integrates C compiled from
``model.dynamics()`` with its forward derivative (:func:`chs_ocp.sim.codegen.compiled`:
compiled once, then loaded from the cache in milliseconds) when a C compiler exists, else
CasADi's virtual machine (VM); ``"never"`` always uses the VM. The compiled function gives
the VM's values to rounding, and the integrators' Jacobians from its forward derivative
exactly. Measured on 60 s of the turn of ``problems/open_loop_turn.toml`` with the 3-MBC
train (``benchmarks/bench_codegen.py``, a loaded 2-core machine): the first compilation
takes 8-14 s, a cache hit in a new process about 50 ms, and the whole ``simulate()`` call is
5.0 times faster with cvodes (15.8 -> 3.2 s) and 9.3 times with rk4 at 2.5 ms (7.5 -> 0.8 s):
the first compilation pays for itself within one such run.
"""

from __future__ import annotations

import math
import re
import warnings
from enum import StrEnum
from typing import Any, Literal

import casadi as ca
import numpy as np

from chs_ocp.config.declare import choice, declared, integer, quantity
from chs_ocp.sim.codegen import CodegenWarning, CompileError, compiled
from chs_ocp.sim.interrupt import interruptible

__all__ = [
    "Method",
    "SimOptions",
    "add_counters",
    "build_integrator",
    "fixed_step_substeps",
    "parse_method",
    "plant_function",
    "short_error",
    "spectral_radius",
]


class Method(StrEnum):
    """Integration method of :func:`chs_ocp.sim.simulate.simulate` (see the module docstring)."""

    CVODES = "cvodes"
    IDAS = "idas"
    RK4 = "rk4"
    COLLOCATION = "collocation"


_PLUGIN = {
    Method.CVODES: "cvodes",
    Method.IDAS: "idas",
    Method.RK4: "rk",
    Method.COLLOCATION: "collocation",
}

# Largest internal step [s] of the fixed-step methods when ``SimOptions.substeps`` is None:
# the default dt of 0.05 s then gets 20 RK4 steps or 5 Radau steps per interval, which resolves
# the millisecond time constants of smoothed track friction (RK4) or integrates them stably.
_DEFAULT_MAX_STEP = {Method.RK4: 2.5e-3, Method.COLLOCATION: 1.0e-2}

_COLLOCATION_DEGREE = 3

# Default rk4 step: h = _RK4_STABLE_STEP / spectral radius of df/dx at the start (capped at
# _DEFAULT_MAX_STEP); RK4's real stability limit is h |lambda| = 2.785.
_RK4_STABLE_STEP = 2.0


@declared
class SimOptions:
    """Numerical options of :func:`chs_ocp.sim.simulate.simulate`.

    Parameters
    ----------
    reltol : float
        Relative tolerance of the adaptive methods (cvodes, idas) [-].
    abstol : float
        Absolute tolerance of the adaptive methods, in the units of each state.
    substeps : int or None
        Internal steps per output interval of the fixed-step methods (rk4, collocation).
        None chooses ``ceil(dt / h)``: for collocation ``h`` = 10 ms; for rk4
        ``h = min(2 / rho, 2.5 ms)`` with ``rho`` the spectral radius of the Jacobian of
        ``model.dynamics()`` with respect to ``x`` at ``(x0, u(0))`` (see the module
        docstring). Ignored by the adaptive methods.
    max_num_steps : int
        Maximum number of internal steps of the adaptive methods per output interval; the
        integrator fails (and the simulation stops) beyond it.
    compile : str
        ``"auto"``: compiled C of the dynamics (cached) when a C compiler exists;
        ``"never"``: CasADi's virtual machine (see the module docstring).
    multistep : str
        cvodes' method: ``"bdf"`` (with Newton iterations: for stiff models), ``"adams"``
        (with functional iterations: for non-stiff ones) or ``"auto"``: Adams for a model of
        the relaxed formulation (no fast modes, ``docs/formulation.md``; 4x faster there),
        BDF otherwise.
    """

    reltol: float = quantity("-", "relative tolerance of cvodes and idas", default=1e-8,
                             gt=0.0, le=1.0)
    abstol: float = quantity("state units", "absolute tolerance of cvodes and idas",
                             default=1e-8, gt=0.0, le=1e3)
    substeps: int | None = integer("internal steps per output interval of rk4 and collocation "
                                   "(None: chosen from the Jacobian)", default=None, ge=1,
                                   le=1_000_000)
    max_num_steps: int = integer("internal steps of cvodes and idas per output interval",
                                 default=10_000, ge=1, le=100_000_000)
    compile: Literal["auto", "never"] = choice(
        "compiled C of the dynamics: auto (cached, when a C compiler exists) or never "
        "(CasADi's virtual machine)", default="auto")
    multistep: Literal["auto", "bdf", "adams"] = choice(
        "cvodes' method: bdf (stiff), adams (non-stiff) or auto (adams for the relaxed "
        "formulation)", default="auto")


def parse_method(method: Method | str | None) -> Method:
    """Return the :class:`Method` for ``method`` (None -> cvodes)."""
    if method is None:
        return Method.CVODES
    try:
        return Method(method)
    except ValueError:
        allowed = ", ".join(repr(m.value) for m in Method)
        raise ValueError(f"method must be one of {allowed} or None, got {method!r}") from None


def fixed_step_substeps(method: Method, dt: float, options: SimOptions, dynamics: ca.Function,
                        x0: np.ndarray, u0: np.ndarray) -> int | None:
    """Internal steps per interval of a fixed-step method (None for adaptive methods).

    Parameters
    ----------
    method : Method
        The integration method.
    dt : float
        Output interval [s].
    options : SimOptions
        ``substeps``, if set, is returned as it is.
    dynamics : casadi.Function
        ``xdot = f(x, u)`` (for the rk4 step from its spectral radius).
    x0 : numpy.ndarray, shape (nx,)
        Initial state.
    u0 : numpy.ndarray, shape (nu,)
        First input.

    Returns
    -------
    int or None
        ``ceil(dt / h)`` with ``h`` the method's default step (see the module docstring).
    """
    if method not in _DEFAULT_MAX_STEP:
        return None
    if options.substeps is not None:
        return options.substeps
    h = _DEFAULT_MAX_STEP[method]
    if method is Method.RK4:
        rho = spectral_radius(dynamics, x0, u0)
        if math.isfinite(rho) and rho > 0.0:
            h = min(h, _RK4_STABLE_STEP / rho)
    return max(1, math.ceil(dt / h - 1e-9))


def spectral_radius(dynamics: ca.Function, x: np.ndarray, u: np.ndarray) -> float:
    """Largest ``|lambda|`` of the Jacobian ``df/dx`` of ``xdot = f(x, u)`` at a point [1/s].

    Parameters
    ----------
    dynamics : casadi.Function
        ``xdot = f(x, u)`` with named inputs ``'x'``, ``'u'`` and output ``'xdot'``.
    x : numpy.ndarray, shape (nx,)
        State.
    u : numpy.ndarray, shape (nu,)
        Input.

    Returns
    -------
    float
        ``max |eig(df/dx)|``; NaN if the Jacobian is not finite (e.g. a non-finite input).
    """
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        return math.nan
    try:
        with interruptible():
            f = dynamics.expand()
        sym = ca.SX.sym
    except RuntimeError:  # MX function with calls that cannot be expanded
        f = dynamics
        sym = ca.MX.sym
    xs, us = sym("x", f.size1_in("x")), sym("u", f.size1_in("u"))
    jac = ca.Function("jac_x", [xs, us], [ca.jacobian(f(x=xs, u=us)["xdot"], xs)])
    matrix = np.asarray(jac(x, u), dtype=float)
    if not np.all(np.isfinite(matrix)):
        return math.nan
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def plant_function(dynamics: ca.Function, options: SimOptions) -> ca.Function:
    """The dynamics the integrator evaluates: compiled (cached) or ``dynamics`` itself.

    Parameters
    ----------
    dynamics : casadi.Function
        ``xdot = f(x, u)``.
    options : SimOptions
        ``compile``: ``"never"`` returns ``dynamics``; ``"auto"`` returns
        :func:`chs_ocp.sim.codegen.compiled` of it (``dynamics`` itself, with a
        :class:`chs_ocp.sim.codegen.CodegenWarning`, without a C compiler or when the
        compilation fails).
    """
    if options.compile == "never":
        return dynamics
    try:
        return compiled(dynamics)
    except CompileError as exc:
        warnings.warn(f"{exc}; CasADi's virtual machine evaluates the model", CodegenWarning,
                      stacklevel=3)
        return dynamics


def build_integrator(
    dynamics: ca.Function, method: Method, substeps: int | None, options: SimOptions,
    stiff: bool = True,
) -> ca.Function:
    """One-interval integrator of ``dx/ds = h f(x, u)``, ``s in [0, 1]``, with ``p = h`` [s].

    Inputs ``x0`` (nx,), ``u`` (nu,), ``p`` (1,); output ``xf`` (nx,) at ``s = 1``. ``stiff``
    chooses cvodes' method when ``options.multistep`` is ``"auto"``.
    """
    try:
        with interruptible():
            f = dynamics.expand()
        sym = ca.SX.sym
    except RuntimeError:
        f = dynamics  # compiled code, or calls that cannot be expanded (e.g. a linsol)
        sym = ca.MX.sym
    x = sym("x", f.size1_in("x"))
    u = sym("u", f.size1_in("u"))
    h = sym("h")
    dae = {"x": x, "u": u, "p": h, "ode": h * f(x=x, u=u)["xdot"]}
    if method in (Method.CVODES, Method.IDAS):
        opts: dict[str, Any] = {
            "reltol": options.reltol,
            "abstol": options.abstol,
            "max_num_steps": options.max_num_steps,
        }
        adams = options.multistep == "adams" or (options.multistep == "auto" and not stiff)
        if method is Method.CVODES and adams:
            opts.update(linear_multistep_method="adams", nonlinear_solver_iteration="functional")
    elif method is Method.RK4:
        opts = {"number_of_finite_elements": substeps}
    else:
        opts = {
            "number_of_finite_elements": substeps,
            "collocation_scheme": "radau",
            "interpolation_order": _COLLOCATION_DEGREE,
        }
    return ca.integrator("plant", _PLUGIN[method], dae, 0.0, 1.0, opts)


def add_counters(counters: dict[str, int], stats: dict[str, Any]) -> None:
    """Add the integer counters of one integrator call (forward problem only) to ``counters``."""
    for key, value in stats.items():
        if isinstance(value, int) and not isinstance(value, bool) and not key.endswith("B"):
            counters[key] = counters.get(key, 0) + value


def short_error(error: str) -> str:
    """The informative line of a CasADi error message, without source paths."""
    lines = [
        line.strip()
        for line in error.splitlines()
        if line.strip() and not line.startswith("Error in Function")
    ]
    line = lines[0] if lines else error.strip()
    return re.sub(r"^\S*\.(?:cpp|hpp):\d+:\s*", "", line)
