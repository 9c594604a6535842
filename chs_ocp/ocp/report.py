"""The result of a solve: the solution on the grid and, on failure, the violated constraints.

:func:`solution_result` packages the solution (or the last iterate of a failed solve) as a
:class:`chs_ocp.sim.results.Result` of kind ``"ocp"``; :func:`violations` measures every named
constraint group (:func:`chs_ocp.ocp.solver.constraint_groups`) at given values, and the
message of a failed solve names those violated by more than 1e-4.
"""

from __future__ import annotations

import numpy as np

from chs_ocp.sim.results import Result

__all__ = ["solution_result", "violations"]


def violations(groups, value) -> dict[str, float]:
    """Largest violation of every constraint group at the given values.

    Parameters
    ----------
    groups : list of (str, casadi.MX, lower, upper)
        Named constraint groups (:func:`chs_ocp.ocp.solver.constraint_groups`).
    value : callable
        ``value(expr)``: the numeric value of an ``Opti`` expression (``sol.value``, or
        ``opti.debug.value`` at the last iterate).

    Returns
    -------
    dict
        Group name -> largest violation (>= 0, in the units of the group; inf where the
        values are not finite).
    """
    out = {}
    for name, expr, lower, upper in groups:
        val = np.reshape(np.asarray(value(expr), dtype=float), expr.shape)
        val = np.where(np.isfinite(val), val, np.inf)  # a diverged iterate violates everything
        lo = np.broadcast_to(np.asarray(lower, dtype=float), val.shape) if np.ndim(lower) \
            else lower
        hi = np.broadcast_to(np.asarray(upper, dtype=float), val.shape) if np.ndim(upper) \
            else upper
        out[name] = float(np.max(np.maximum(np.maximum(lo - val, val - hi), 0.0), initial=0.0))
    return out


def solution_result(problem, method, options, groups, value, success, stats, elapsed, z, acc,
                    big_t, objective) -> Result:
    """Package the solution (or the last iterate) as a Result.

    Parameters
    ----------
    problem : OCP
        The solved problem.
    method : Transcription
        Its transcription (``intervals``, the name in the stats).
    options : SolverOptions
        The NLP solver options (``solver``, the name in the stats).
    groups : list of (str, casadi.MX, lower, upper)
        Named constraint groups, measured by :func:`violations`.
    value : callable
        ``value(expr)``: numeric value of an ``Opti`` expression at the solution or the last
        iterate.
    success : bool
        Whether the solver converged.
    stats : dict
        ``opti.stats()`` (``return_status``, ``iter_count``).
    elapsed : float
        Solve time [s].
    z, acc : casadi.MX
        Augmented states ``[x; V_t]`` (nx + nu, n + 1) and track accelerations (nu, n).
    big_t : casadi.MX or float
        Final time [s].
    objective : casadi.MX
        The objective.

    Returns
    -------
    Result
        Kind ``"ocp"`` (see :func:`chs_ocp.ocp.solver.solve`).
    """
    model = problem.model
    nx, n = model.nx, method.intervals
    zv = np.atleast_2d(value(z))
    t_final = float(value(big_t)) if problem.final_time is None else problem.final_time
    t = np.linspace(0.0, t_final, n + 1)
    x, u = zv[:nx, :].T, zv[nx:, :].T
    out_fn = model.outputs().map(n + 1)
    outs = dict(zip(model.output_names, (np.array(v).ravel() for v in out_fn(x.T, u.T)),
                    strict=True))
    accel = np.atleast_2d(value(acc)).reshape(model.nu, n).T
    for j, name in enumerate(model.input_names):
        outs[f"a_{name}"] = np.r_[accel[:, j], accel[-1, j]]
    measured = violations(groups, value)
    violated = {k: v for k, v in measured.items() if v > 1e-4}
    status = stats.get("return_status", "unknown")
    message = status if success else (
        f"{status}; violated constraints at the last iterate: "
        + (", ".join(f"{k} (by {v:.3g})" for k, v in sorted(violated.items(),
                                                            key=lambda kv: -kv[1]))
           or "none above 1e-4 (dynamics defects or no convergence)"))
    return Result(
        t=t, x=x, u=u, state_names=model.state_names, input_names=model.input_names,
        outputs=outs, success=success, message=message, cost=float(value(objective)),
        kind="ocp",
        stats={"solver": options.solver, "return_status": status,
               "iterations": int(stats.get("iter_count", -1)), "solve_time_s": elapsed,
               "transcription": type(method).__name__, "intervals": n},
        metrics={"final_time_s": t_final, "constraint_violation": measured},
        metadata={"model": model.params.to_dict(), "model_file": model.params.source},
    )
