"""Open- and closed-loop simulation of a model with CasADi's integrators.

The simulator advances the plant ``xdot = f(x, u)`` (``model.dynamics()``) over an output
grid ``t_k = k dt`` (the last interval is shortened so that the grid ends at ``t_final``).
The input is held constant on every interval (zero-order hold), whatever form ``controls``
takes:

- a constant vector ``(nu,)``;
- an array ``(n_steps, nu)``, row ``k`` applied on ``[t_k, t_{k+1})``;
- a callable controller ``u(t, x) -> (nu,)``, evaluated at the start of every interval
  (e.g. ``controller.step`` of an NMPC object).

One CasADi integrator is built per call of :func:`simulate`. It integrates one interval in the
normalised time ``s in [0, 1]`` with the interval length ``h`` as parameter,
``dx/ds = h f(x, u)``, so that the same integrator Function serves every interval, including a
shorter last one, and every form of ``controls`` gives the same answer. Stepping one interval
at a time keeps the trajectory when a step fails or the user interrupts, lets the simulator
check the state after every step (``model.check_state``) and report progress; its overhead is
tens of microseconds per interval.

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
"""

from __future__ import annotations

import dataclasses
import math
import re
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import casadi as ca
import numpy as np

from chs_ocp.sim.results import Result

__all__ = ["DEFAULT_DT", "Method", "SimOptions", "simulate", "spectral_radius", "time_grid"]

DEFAULT_DT = 0.05
"""Default output and control interval [s]."""

Controls = np.ndarray | list | tuple | float | Callable[[float, np.ndarray], Any]
Progress = Callable[[int, float, float], None]


class Method(StrEnum):
    """Integration method of :func:`simulate` (see the module docstring)."""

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


@dataclass(frozen=True)
class SimOptions:
    """Numerical options of :func:`simulate`.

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
    """

    reltol: float = 1e-8
    abstol: float = 1e-8
    substeps: int | None = None
    max_num_steps: int = 10_000

    def __post_init__(self) -> None:
        for name in ("reltol", "abstol"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SimOptions.{name} must be a positive number, got {value!r}")
        if self.substeps is not None and (
            isinstance(self.substeps, bool)
            or not isinstance(self.substeps, int)
            or self.substeps < 1
        ):
            raise ValueError(
                f"SimOptions.substeps must be a positive integer or None, got {self.substeps!r}"
            )
        if (
            isinstance(self.max_num_steps, bool)
            or not isinstance(self.max_num_steps, int)
            or self.max_num_steps < 1
        ):
            raise ValueError(
                f"SimOptions.max_num_steps must be a positive integer, got {self.max_num_steps!r}"
            )


def simulate(
    model: Any,
    x0: Any,
    controls: Controls,
    t_final: float,
    dt: float | None = None,
    method: Method | str | None = None,
    options: SimOptions | None = None,
    progress: Progress | None = None,
) -> Result:
    """Simulate ``xdot = f(x, u)`` from ``x0`` over ``[0, t_final]``.

    Parameters
    ----------
    model : object
        Provides ``dynamics()`` (``casadi.Function`` ``xdot = f(x, u)``, inputs ``'x'`` (nx, 1)
        and ``'u'`` (nu, 1)), ``outputs()`` (named scalar outputs of ``(x, u)``),
        ``state_names``, ``input_names``, ``nx``, ``nu`` and ``params`` (``to_dict()``,
        ``source``, ``name``); optionally ``check_state(x) -> str | None``, called after every
        interval: a message stops the simulation (an event).
    x0 : array_like, shape (nx,)
        Initial state (SI units, radians). Must be finite and, if the model has
        ``check_state``, possible.
    controls : array_like or callable
        Constant input (nu,); or per-interval inputs (n_steps, nu), row ``k`` held on
        ``[t_k, t_{k+1})``; or a controller ``u(t, x) -> (nu,)`` with ``t`` [s] and ``x``
        (nx,), evaluated at the start of every interval (zero-order hold).
    t_final : float
        Final time [s], > 0.
    dt : float, optional
        Output and control interval [s], > 0; default :data:`DEFAULT_DT` (0.05 s). The grid
        is ``t_k = k dt``, ``n_steps = ceil(t_final / dt)``, with the last interval shortened
        to end at ``t_final``.
    method : Method or str, optional
        ``"cvodes"`` (default), ``"idas"``, ``"rk4"`` or ``"collocation"``.
    options : SimOptions, optional
        Tolerances, fixed-step substeps, step limits; default ``SimOptions()``.
    progress : callable, optional
        ``progress(step, t, t_final)`` called after every completed interval, ``step`` =
        number of intervals done (1 .. n_steps), ``t`` [s] the time reached.

    Returns
    -------
    Result
        ``kind="simulation"``. ``t`` (n,) [s]; ``x`` (n, nx); ``u`` (n, nu), row ``k`` the
        input applied on ``[t_k, t_{k+1})`` and the last row repeating the last applied input;
        ``outputs`` name -> (n,) evaluated at ``(x[k], u[k])``. ``stats`` holds ``method``,
        ``dt``, ``substeps`` and ``step_s`` (fixed-step methods), ``reltol``, ``abstol``,
        ``n_steps`` (planned), ``n_intervals`` (done), ``stop_reason`` (``"completed"``,
        ``"event"``, ``"solver_failure"``, ``"non_finite_state"``, ``"non_finite_control"`` or
        ``"interrupted"``), ``wall_time_s`` (time loop, integrator and controller),
        ``integrator_time_s``,
        ``controller_time_s``, ``real_time_factor`` (simulated time / ``wall_time_s``) and
        ``integrator`` (summed CasADi counters, e.g. ``nsteps``).

        On an event, ``success`` is False, ``message`` is the message of ``check_state`` and
        the trajectory ends with the offending state. On a solver failure, a non-finite state
        or input, the trajectory ends at the last good state and ``message`` says when and
        why; ``stats["solver_error"]`` holds the full CasADi error. On ``KeyboardInterrupt``
        the computed part is returned with ``message="interrupted"``.

    Raises
    ------
    ValueError
        For invalid arguments (naming the argument), an impossible ``x0``, or a controller
        returning an input of the wrong shape.
    """
    opts = SimOptions() if options is None else options
    if not isinstance(opts, SimOptions):
        raise ValueError(f"options must be a SimOptions or None, got {type(opts).__name__}")
    meth = _parse_method(method)
    nx, nu = int(model.nx), int(model.nu)
    x_init = _as_vector(x0, nx, "x0")
    if not np.all(np.isfinite(x_init)):
        raise ValueError(f"x0 must be finite, got {x_init}")
    if not (_is_real(t_final) and math.isfinite(t_final) and t_final > 0):
        raise ValueError(f"t_final must be a positive finite number [s], got {t_final!r}")
    step = DEFAULT_DT if dt is None else dt
    if not (_is_real(step) and math.isfinite(step) and step > 0):
        raise ValueError(f"dt must be a positive finite number [s], got {dt!r}")
    grid = time_grid(float(t_final), float(step))
    n_steps = grid.size - 1
    control_at, control_mode = _control_schedule(controls, n_steps, nu)
    check = getattr(model, "check_state", None)
    if check is not None:
        reason = check(x_init.copy())
        if reason:
            raise ValueError(f"x0 is not a possible state: {reason}")
    if progress is not None and not callable(progress):
        raise ValueError("progress must be a callable progress(step, t, t_final) or None")

    xs, us = [x_init], []
    stop_reason, message, solver_error = "completed", "", None
    counters: dict[str, int] = {}
    t_integ = t_ctrl = 0.0
    wall_start = time.perf_counter()
    # the first input is needed for the default rk4 step, so it is evaluated before the loop
    u_first = control_at(0, float(grid[0]), x_init.copy())
    t_ctrl = time.perf_counter() - wall_start
    tic = time.perf_counter()
    substeps = _substeps(meth, float(step), opts, model.dynamics(), x_init, u_first)
    integ = _build_integrator(model.dynamics(), meth, substeps, opts)
    wall_start += time.perf_counter() - tic  # building is not part of the time loop
    interrupt = InterruptWatch()
    try:
        for k in range(n_steps):
            t0, t1 = float(grid[k]), float(grid[k + 1])
            if k == 0:
                u = u_first
            else:
                tic = time.perf_counter()
                u = control_at(k, t0, xs[-1].copy())
                t_ctrl += time.perf_counter() - tic
            us.append(u)
            if not np.all(np.isfinite(u)):
                stop_reason = "non_finite_control"
                message = f"non-finite input {u} at t = {t0:.6g} s"
                break
            tic = time.perf_counter()
            try:
                with interrupt:
                    xf = integ(x0=xs[-1], u=u, p=t1 - t0)["xf"]
            except RuntimeError as err:
                if interrupt.seen:  # Ctrl-C inside the integrator: CasADi reports a failure
                    raise KeyboardInterrupt from err
                stop_reason, solver_error = "solver_failure", str(err)
                message = (
                    f"{meth.value} failed on the interval [{t0:.6g}, {t1:.6g}] s: "
                    f"{_short_error(solver_error)}"
                )
                break
            finally:
                t_integ += time.perf_counter() - tic
            _accumulate(counters, integ.stats())
            x = np.asarray(xf, dtype=float).ravel()
            if not np.all(np.isfinite(x)):
                stop_reason = "non_finite_state"
                message = f"non-finite state after the interval [{t0:.6g}, {t1:.6g}] s"
                break
            xs.append(x)
            if check is not None:
                reason = check(x.copy())
                if reason:
                    stop_reason, message = "event", str(reason)
                    break
            if progress is not None:
                progress(k + 1, t1, float(t_final))
    except KeyboardInterrupt:
        stop_reason, message = "interrupted", "interrupted"
    wall = time.perf_counter() - wall_start

    n = len(xs)
    t = grid[:n].copy()
    x = np.vstack(xs)
    u = _pad_controls(us, n, nu)
    stats: dict[str, Any] = {
        "method": meth.value,
        "dt": float(step),
        "substeps": substeps,
        "step_s": None if substeps is None else float(step) / substeps,
        "reltol": opts.reltol,
        "abstol": opts.abstol,
        "max_num_steps": opts.max_num_steps,
        "n_steps": n_steps,
        "n_intervals": n - 1,
        "stop_reason": stop_reason,
        "wall_time_s": wall,
        "integrator_time_s": t_integ,
        "controller_time_s": t_ctrl,
        "real_time_factor": float(t[-1]) / wall if wall > 0 else None,
        "integrator": counters,
    }
    if solver_error is not None:
        stats["solver_error"] = solver_error
    params = model.params
    metadata = {
        "model_name": params.name,
        "model_file": str(params.source),
        "model": params.to_dict(),
        "model_options": _options_dict(model),
        "x0": x_init.tolist(),
        "controls": control_mode,
        "t_final": float(t_final),
    }
    return Result(
        t=t,
        x=x,
        u=u,
        state_names=tuple(model.state_names),
        input_names=tuple(model.input_names),
        outputs=_evaluate_outputs(model.outputs(), x, u),
        success=stop_reason == "completed",
        message=message,
        stats=stats,
        metadata=metadata,
        kind="simulation",
    )


class InterruptWatch:
    """Notes a Ctrl-C (SIGINT) during a CasADi call, which CasADi turns into a solver error.

    A context manager: inside it (main thread only) SIGINT sets :attr:`seen` and raises
    ``KeyboardInterrupt`` as usual.
    """

    def __init__(self) -> None:
        self.seen = False
        self._previous: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        self.seen = True
        raise KeyboardInterrupt

    def __enter__(self) -> InterruptWatch:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def _parse_method(method: Method | str | None) -> Method:
    """Return the :class:`Method` for ``method`` (None -> cvodes)."""
    if method is None:
        return Method.CVODES
    try:
        return Method(method)
    except ValueError:
        allowed = ", ".join(repr(m.value) for m in Method)
        raise ValueError(f"method must be one of {allowed} or None, got {method!r}") from None


def _is_real(value: Any) -> bool:
    """True for a real number (Python or NumPy), False for bools and everything else."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_
    )


def _as_vector(value: Any, n: int, name: str) -> np.ndarray:
    """Return ``value`` as a float vector (n,); accepts (n,), (n, 1), (1, n), scalars if n = 1."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric vector of length {n}") from None
    if arr.size != n or arr.squeeze().ndim > 1:
        raise ValueError(f"{name} must have shape ({n},), got shape {arr.shape}")
    return arr.reshape(n).copy()


def time_grid(t_final: float, dt: float) -> np.ndarray:
    """Output and control grid of :func:`simulate`: ``t_k = k dt``, ending at ``t_final``.

    ``n_steps = ceil(t_final / dt)`` (a ratio within 1e-9 of an integer counts as that
    integer); the last interval is shortened to end at ``t_final``.

    Parameters
    ----------
    t_final, dt : float
        Final time and interval [s], both > 0.

    Returns
    -------
    numpy.ndarray, shape (n_steps + 1,)
        Grid [s].
    """
    ratio = t_final / dt
    nearest = round(ratio)
    n_steps = max(1, nearest) if math.isclose(ratio, nearest, rel_tol=1e-9) else math.ceil(ratio)
    grid = np.arange(n_steps + 1, dtype=float) * dt
    grid[-1] = t_final
    return grid


def _control_schedule(
    controls: Controls, n_steps: int, nu: int
) -> tuple[Callable[[int, float, np.ndarray], np.ndarray], str]:
    """Turn ``controls`` into ``control_at(k, t_k, x_k) -> u_k`` (nu,) and a mode name."""
    if callable(controls):

        def from_controller(k: int, t: float, x: np.ndarray) -> np.ndarray:
            value = controls(t, x)
            try:
                return _as_vector(value, nu, "the input returned by controls(t, x)")
            except ValueError as err:
                raise ValueError(f"{err} at t = {t:.6g} s") from None

        return from_controller, "callable"
    try:
        arr = np.asarray(controls, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"controls must be an array (nu,) or (n_steps, nu) or a callable u(t, x), "
            f"got {type(controls).__name__}"
        ) from None
    if not np.all(np.isfinite(arr)):
        raise ValueError("controls must be finite")
    if arr.ndim == 2 and arr.shape == (n_steps, nu):
        table = arr.copy()
        return (lambda k, t, x: table[k].copy()), "array"
    if arr.size == nu and arr.squeeze().ndim <= 1:
        const = arr.reshape(nu).copy()
        return (lambda k, t, x: const.copy()), "constant"
    raise ValueError(
        f"controls must have shape ({nu},) (constant) or ({n_steps}, {nu}) "
        f"(one row per interval), got shape {arr.shape}"
    )


def _substeps(method: Method, dt: float, options: SimOptions, dynamics: ca.Function,
              x0: np.ndarray, u0: np.ndarray) -> int | None:
    """Internal steps per interval of a fixed-step method (None for adaptive methods)."""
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


def _options_dict(model: Any) -> dict[str, Any] | None:
    """``dataclasses.asdict(model.options)`` (JSON-able), None for a model without options."""
    options = getattr(model, "options", None)
    if options is None or not dataclasses.is_dataclass(options):
        return None
    return {k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(options).items()}


def _build_integrator(
    dynamics: ca.Function, method: Method, substeps: int | None, options: SimOptions
) -> ca.Function:
    """One-interval integrator of ``dx/ds = h f(x, u)``, ``s in [0, 1]``, with ``p = h`` [s].

    Inputs ``x0`` (nx,), ``u`` (nu,), ``p`` (1,); output ``xf`` (nx,) at ``s = 1``.
    """
    try:
        f = dynamics.expand()
        sym = ca.SX.sym
    except RuntimeError:  # MX function with calls that cannot be expanded (e.g. a linsol)
        f = dynamics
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
    elif method is Method.RK4:
        opts = {"number_of_finite_elements": substeps}
    else:
        opts = {
            "number_of_finite_elements": substeps,
            "collocation_scheme": "radau",
            "interpolation_order": _COLLOCATION_DEGREE,
        }
    return ca.integrator("plant", _PLUGIN[method], dae, 0.0, 1.0, opts)


def _accumulate(counters: dict[str, int], stats: dict[str, Any]) -> None:
    """Add the integer counters of one integrator call (forward problem only) to ``counters``."""
    for key, value in stats.items():
        if isinstance(value, int) and not isinstance(value, bool) and not key.endswith("B"):
            counters[key] = counters.get(key, 0) + value


def _short_error(error: str) -> str:
    """The informative line of a CasADi error message, without source paths."""
    lines = [
        line.strip()
        for line in error.splitlines()
        if line.strip() and not line.startswith("Error in Function")
    ]
    line = lines[0] if lines else error.strip()
    return re.sub(r"^\S*\.(?:cpp|hpp):\d+:\s*", "", line)


def _pad_controls(us: list[np.ndarray], n: int, nu: int) -> np.ndarray:
    """Inputs (n, nu) for n samples: the applied ones, the last one repeated (NaN if none)."""
    rows = list(us) if us else [np.full(nu, np.nan)]
    rows = rows + [rows[-1]] * (n - len(rows))
    return np.vstack(rows).reshape(n, nu)


def _evaluate_outputs(outputs: ca.Function, x: np.ndarray, u: np.ndarray) -> dict[str, np.ndarray]:
    """Evaluate the named outputs on the whole trajectory at once (name -> (n,))."""
    n = x.shape[0]
    values = outputs.map(n)(x=x.T, u=u.T)
    result = {}
    for name in outputs.name_out():
        arr = np.asarray(values[name], dtype=float).T  # (n, size of the output)
        result[name] = arr.ravel() if arr.shape[1] == 1 else arr
    return result
