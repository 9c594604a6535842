"""Open- and closed-loop simulation of a model with CasADi's integrators.

The simulator advances the plant ``xdot = f(x, u)`` (``model.dynamics()``) over an output
grid ``t_k = k dt`` (the last interval is shortened so that the grid ends at ``t_final``).
The input is held constant on every interval (zero-order hold), whatever form ``controls``
takes (:mod:`chs_ocp.sim.controls`):

- a constant vector ``(nu,)``;
- an array ``(n_steps, nu)``, row ``k`` applied on ``[t_k, t_{k+1})``;
- a callable controller ``u(t, x) -> (nu,)``, evaluated at the start of every interval
  (e.g. ``controller.step`` of an NMPC object).

One CasADi integrator is built per call of :func:`simulate` (:mod:`chs_ocp.sim.integrators`:
the methods cvodes, idas, rk4 and collocation), on compiled and cached C code of the dynamics
by default (``SimOptions.compile``, :mod:`chs_ocp.sim.codegen`). It integrates one interval
in the normalised time ``s in [0, 1]`` with the interval length ``h`` as parameter,
``dx/ds = h f(x, u)``, so that the same integrator Function serves every interval,
including a shorter last one, and every form of ``controls`` gives the same answer. Stepping
one interval at a time keeps the trajectory when a step fails or the user interrupts, lets the
simulator check the state after every step (``model.check_state``) and report progress; its
overhead is tens of microseconds per interval. This module holds that time loop and assembles its
:class:`chs_ocp.sim.results.Result`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from chs_ocp.sim.controls import (
    DEFAULT_DT,
    Controls,
    as_vector,
    control_schedule,
    is_real,
    pad_controls,
    time_grid,
)
from chs_ocp.sim.integrators import (
    Method,
    SimOptions,
    add_counters,
    build_integrator,
    fixed_step_substeps,
    parse_method,
    plant_function,
    short_error,
    spectral_radius,
)
from chs_ocp.sim.interrupt import DeferredStop, interruptible
from chs_ocp.sim.results import Result

__all__ = [
    "DEFAULT_DT",
    "Controls",
    "Method",
    "SimOptions",
    "simulate",
    "spectral_radius",
    "time_grid",
]

Progress = Callable[[int, float, float], None]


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
        ``controller_time_s``, ``real_time_factor`` (simulated time / ``wall_time_s``),
        ``build_time_s`` (building the integrator, including compiling or loading the
        compiled dynamics; not in ``wall_time_s``), ``compiled`` (whether the integrator
        evaluates compiled code, ``SimOptions.compile``) and ``integrator`` (summed CasADi
        counters, e.g. ``nsteps``).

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
    meth = parse_method(method)
    nx, nu = int(model.nx), int(model.nu)
    x_init = as_vector(x0, nx, "x0")
    if not np.all(np.isfinite(x_init)):
        raise ValueError(f"x0 must be finite, got {x_init}")
    if not (is_real(t_final) and math.isfinite(t_final) and t_final > 0):
        raise ValueError(f"t_final must be a positive finite number [s], got {t_final!r}")
    step = DEFAULT_DT if dt is None else dt
    if not (is_real(step) and math.isfinite(step) and step > 0):
        raise ValueError(f"dt must be a positive finite number [s], got {dt!r}")
    grid = time_grid(float(t_final), float(step))
    n_steps = grid.size - 1
    control_at, control_mode = control_schedule(controls, n_steps, nu)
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
    dynamics = model.dynamics()
    substeps = fixed_step_substeps(meth, float(step), opts, dynamics, x_init, u_first)
    plant = plant_function(dynamics, opts)
    integ = build_integrator(plant, meth, substeps, opts,
                             stiff=not getattr(model, "relaxed", False))
    build_time = time.perf_counter() - tic
    wall_start += build_time  # building (and compiling) is not part of the time loop
    try:
        # a stop signal stops the loop between intervals (DeferredStop) or inside CasADi
        # (interruptible): never in the middle of numpy's conversion of its results
        with DeferredStop() as stop:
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
                    # a stop signal inside the integrator is a KeyboardInterrupt, whether CasADi
                    # reports it as a failure or (CVODES retrying a failed right-hand side) not
                    with interruptible():
                        xf = integ(x0=xs[-1], u=u, p=t1 - t0)["xf"]
                except RuntimeError as err:
                    stop_reason, solver_error = "solver_failure", str(err)
                    message = (
                        f"{meth.value} failed on the interval [{t0:.6g}, {t1:.6g}] s: "
                        f"{short_error(solver_error)}"
                    )
                    break
                finally:
                    t_integ += time.perf_counter() - tic
                add_counters(counters, integ.stats())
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
                stop.check()
    except KeyboardInterrupt:
        stop_reason, message = "interrupted", "interrupted"
    wall = time.perf_counter() - wall_start

    n = len(xs)
    t = grid[:n].copy()
    x = np.vstack(xs)
    u = pad_controls(us, n, nu)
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
        "build_time_s": build_time,
        "compiled": plant is not dynamics,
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


def _options_dict(model: Any) -> dict[str, Any] | None:
    """``dataclasses.asdict(model.options)`` (JSON-able), None for a model without options."""
    options = getattr(model, "options", None)
    if options is None or not dataclasses.is_dataclass(options):
        return None
    return {k: list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(options).items()}


def _evaluate_outputs(outputs: ca.Function, x: np.ndarray, u: np.ndarray) -> dict[str, np.ndarray]:
    """Evaluate the named outputs on the whole trajectory at once (name -> (n,))."""
    n = x.shape[0]
    values = outputs.map(n)(x=x.T, u=u.T)
    result = {}
    for name in outputs.name_out():
        arr = np.asarray(values[name], dtype=float).T  # (n, size of the output)
        result[name] = arr.ravel() if arr.shape[1] == 1 else arr
    return result
