"""Solving a trajectory-optimization problem: NLP solver options, initial guess, transcription.

:func:`solve` transcribes an :class:`chs_ocp.ocp.statement.OCP` with a strategy of
:mod:`chs_ocp.ocp.transcription` onto ``casadi.Opti`` and solves it with IPOPT (default) or
fatrop (:class:`SolverOptions`), warm started from a :class:`Guess` or the initial state held.
Every inequality of the problem is imposed as a named group (:func:`constraint_groups`), so
that a failed solve reports its violated constraints by name (:mod:`chs_ocp.ocp.report`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from chs_ocp.config.declare import choice, declared, integer, option, quantity
from chs_ocp.ocp.coulomb import complementarity_dae
from chs_ocp.ocp.report import solution_result
from chs_ocp.ocp.statement import MAX_REACH, OCP
from chs_ocp.ocp.transcription import Dynamics, MultipleShooting, Transcription
from chs_ocp.sim.results import Result

__all__ = ["Guess", "SolverOptions", "constraint_groups", "solve"]


@declared
class SolverOptions:
    """NLP solver options.

    Attributes
    ----------
    solver : {"ipopt", "fatrop"}
        NLP solver (both ship with CasADi's wheel).
    max_iter : int
        Iteration limit.
    tol : float
        Convergence tolerance.
    verbose : bool
        Print the solver's iteration log.
    expand : bool
        Expand the NLP into one SX graph before solving (fast evaluation of small models; for
        the train the graph and its Hessian take long to build).
    hessian : {"exact", "limited-memory"}
        IPOPT's Hessian of the Lagrangian: exact (CasADi's second derivatives) or a
        limited-memory quasi-Newton (L-BFGS) approximation, which on the train's turn needs
        fewer iterations (the exact Hessian is indefinite there and regularized in most of
        them) and no second derivatives to build or evaluate.
    raw : dict
        Escape hatch: solver-specific options passed on unchanged.
    """

    solver: Literal["ipopt", "fatrop"] = choice("NLP solver", default="ipopt")
    max_iter: int = integer("iteration limit", default=1000, ge=1, le=100_000)
    tol: float = quantity("-", "convergence tolerance", default=1e-6, gt=0.0, le=1.0)
    verbose: bool = option("print the solver's iteration log", default=False)
    expand: bool = option("expand the NLP into one SX graph", default=True)
    hessian: Literal["exact", "limited-memory"] = choice("IPOPT's Hessian of the Lagrangian",
                                                         default="exact")
    raw: dict = field(default_factory=dict)

    def plugin_options(self) -> tuple[dict, dict]:
        """``(casadi options, solver options)`` for ``Opti.solver``."""
        if self.solver == "ipopt":
            solver = {"max_iter": self.max_iter, "tol": self.tol,
                      "print_level": 5 if self.verbose else 0, "sb": "yes",
                      "mu_strategy": "adaptive", "hessian_approximation": self.hessian}
            plugin = {"expand": self.expand, "print_time": self.verbose}
        else:
            solver = {"max_iter": self.max_iter, "tol": self.tol,
                      "print_level": 10 if self.verbose else 0}
            plugin = {"expand": self.expand, "print_time": self.verbose,
                      "structure_detection": "auto", "debug": False}
        solver.update(self.raw)
        return plugin, solver


@dataclass(frozen=True)
class Guess:
    """Initial guess on the transcription grid.

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Times of the guess [s] (interpolated onto the grid).
    x : numpy.ndarray, shape (n, 6N)
        States.
    u : numpy.ndarray, shape (n, 2N)
        Track speeds.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray

    @classmethod
    def from_result(cls, result: Result) -> Guess:
        """Warm start from a simulation or a previous solution."""
        return cls(t=np.asarray(result.t), x=np.asarray(result.x),
                   u=np.asarray(result.u)[: len(result.t)])

    @property
    def duration(self) -> float:
        """Time span of the guess [s]."""
        return float(self.t[-1] - self.t[0])

    def on_grid(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States and track speeds at ``times`` from the guess's start (held beyond its end)."""
        query = self.t[0] + np.asarray(times, dtype=float)
        interp = [np.interp(query, self.t, col) for col in np.column_stack([self.x, self.u]).T]
        data = np.array(interp).T
        nx = self.x.shape[1]
        return data[:, :nx], data[:, nx:]


def solve(
    problem: OCP,
    method: Transcription | None = None,
    options: SolverOptions | None = None,
    guess: Guess | None = None,
) -> Result:
    """Transcribe and solve a trajectory-optimization problem.

    Parameters
    ----------
    problem : OCP
        The continuous-time problem.
    method : MultipleShooting or DirectCollocation, optional
        Transcription (default ``MultipleShooting()``).
    options : SolverOptions, optional
        NLP solver and its options (default IPOPT).
    guess : Guess, optional
        Warm start (e.g. ``Guess.from_result(simulation)``); default: the initial state held
        and, for a free final time, the middle of the time bounds.

    Returns
    -------
    Result
        Kind ``"ocp"``: ``t`` (n,), ``x`` (n, 6N) and ``u`` (n, 2N, track speeds) on the grid
        (n = intervals + 1), named outputs, ``cost``, ``success``, ``message`` (the solver's
        status and, on failure, the constraints that are violated at the last iterate),
        ``stats`` (iterations, solve time, status), ``metrics`` (``final_time_s``,
        ``constraint_violation``), and in ``outputs`` the track accelerations ``a_<input>``.
    """
    method = method or MultipleShooting()
    options = options or SolverOptions()
    model = problem.model
    nx, nu, n = model.nx, model.nu, method.intervals
    opti = ca.Opti()
    z = opti.variable(nx + nu, n + 1)
    acc = opti.variable(nu, n)
    free_time = problem.final_time is None
    if not free_time:
        t_guess = problem.final_time
    elif guess is None or guess.duration <= 0:
        t_guess = sum(problem.time_bounds) / 2
    else:
        t_guess = float(np.clip(guess.duration, *problem.time_bounds))
    ratio = opti.variable() if free_time else None  # T / t_guess: of order one (scaling)
    big_t = t_guess * ratio if free_time else problem.final_time
    h = big_t / n
    x, vt = z[:nx, :], z[nx:, :]

    grid = np.linspace(0.0, t_guess, n + 1)
    if guess is None:
        opti.set_initial(z, np.tile(np.r_[problem.x0, problem.u0], (n + 1, 1)).T)
    else:
        gx, gu = guess.on_grid(grid)
        opti.set_initial(z, np.column_stack([gx, gu]).T)
        opti.set_initial(acc, np.diff(gu, axis=0).T / (t_guess / n))
    if free_time:
        opti.set_initial(ratio, 1.0)
        opti.subject_to(opti.bounded(*problem.time_bounds, big_t))

    dae = None
    if method.needs_dae:
        dae = (complementarity_dae(problem) if problem.dolly_friction == "complementarity"
               else problem.augmented_dae())
    elif problem.dolly_friction == "complementarity":
        raise ValueError("OCP.dolly_friction = 'complementarity' needs the DAE form "
                         "(DirectCollocation(implicit=True))")
    dynamics = Dynamics(problem.augmented_dynamics(), dae,
                        np.r_[model.state_scales(), np.ones(nu)])
    opti.set_linear_scale(z, np.tile(dynamics.row_scale(), (1, n + 1)))
    method.add_dynamics(opti, dynamics, z, acc, h)
    groups = constraint_groups(problem, x, vt, acc)
    opti.subject_to(z[:, 0] == np.r_[problem.x0, problem.u0])
    for _, expr, lower, upper in groups:
        opti.subject_to(opti.bounded(lower, expr, upper))

    cost = problem.objective.time * big_t if free_time else 0.0
    effort = problem.objective.acceleration * ca.sumsqr(acc)  # exact: a is held
    trapezoid = np.r_[0.5, np.ones(n - 1), 0.5]
    for term, data in problem.objective.terms:
        args = [x, vt]
        if data is not None:
            if np.shape(data)[1:] != (n + 1,):
                raise ValueError(f"objective term {term.name()}: data has {np.shape(data)[1:]}"
                                 f" columns, the transcription has {n + 1} nodes")
            args.append(data)
        effort = effort + ca.dot(ca.sum1(term.map(n + 1)(*args)).T, trapezoid)
    opti.minimize(cost + h * effort)
    plugin, solver_opts = options.plugin_options()
    opti.solver(options.solver, plugin, solver_opts)

    start = time.perf_counter()
    error = ""
    try:
        sol = opti.solve()
        value, success = sol.value, True
    except RuntimeError as exc:  # solver failure: report it with the last iterate
        value, success, error = opti.debug.value, False, str(exc).strip().splitlines()[-1]
        try:
            value(z[0, 0])
        except RuntimeError:  # the solver did not start (e.g. fatrop's structure detection)
            initial = opti.initial()

            def value(expr, initial=initial):
                return opti.debug.value(expr, initial)
    elapsed = time.perf_counter() - start
    try:
        stats = opti.stats()
    except RuntimeError:  # the solver stopped before its first iterate
        stats = {"return_status": f"solver error: {error}"}
    return solution_result(problem, method, options, groups, value, success, stats,
                           elapsed, z, acc, big_t, cost + h * effort)


def constraint_groups(problem: OCP, x, vt, acc) -> list[tuple[str, ca.MX, object, object]]:
    """Named groups ``(name, expression, lower, upper)`` of every inequality of the problem.

    Parameters
    ----------
    problem : OCP
        The problem (limits, dolly travel, path and terminal constraints).
    x, vt : casadi.MX
        States (nx, n + 1) and track speeds (nu, n + 1) on the grid.
    acc : casadi.MX
        Track accelerations (nu, n).

    Returns
    -------
    list of (str, casadi.MX, lower, upper)
        The groups, bounds as floats or columns broadcast along the nodes.
    """
    model, lim = problem.model, problem.limits
    n = acc.shape[1]
    groups = [
        ("track speed", vt[:, 1:], -lim.speed, lim.speed),
        ("track acceleration", acc, -lim.acceleration, lim.acceleration),
    ]
    if model.n_mbc + int(model.params.tail) > 1:
        rho, e_d = model.functions().reach.map(n)(x[:, 1:])
        groups.append(("pig reach", rho, -math.inf, MAX_REACH))
        if problem.dolly_limits:
            dolly = model.params.dolly
            groups.append(("dolly travel", e_d, dolly.travel_min + problem.dolly_margin,
                           dolly.travel_max - problem.dolly_margin))
    for con in problem.path_constraints:
        values = con.function.map(n)(x[:, 1:], vt[:, 1:])
        groups.append((con.name, values, _column(con.lower), _column(con.upper)))
    for con in problem.terminal:
        groups.append((con.name, con.function(x[:, -1], vt[:, -1]), _column(con.lower),
                       _column(con.upper)))
    return groups


def _column(bound):
    """Bound as a column (broadcast along the nodes by Opti)."""
    return np.asarray(bound, dtype=float).reshape(-1, 1) if np.ndim(bound) else float(bound)
