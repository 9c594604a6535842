"""Steady states (trim) of a model and the step limits of explicit integration about them.

A steady state of one MBC under constant track speeds is a motion at constant body-frame
velocity ``[v_x, v_y, omega]`` (straight running, or steady turning on a circle): the velocity
rows of ``xdot = f(x, u)`` vanish, the pose rows do not. :func:`steady_state` finds it with
CasADi's ``rootfinder`` (KINSOL: Newton with the exact Jacobian and a line search,
:func:`build_rootfinder`), which :mod:`chs_ocp.control.trim` uses as well. For a chain (N > 1) the
same function solves the velocity rows at the poses of the guess (a quasi-steady trim: the
poses, hence the dolly positions, still move; :func:`chs_ocp.control.trim.trim` is the true one).

The smoothed friction is stiff: ``erf(v / eps)`` acts like a viscous damper of coefficient
``mu W / eps`` near zero sliding speed. :func:`jacobian_eigenvalues` and
:func:`rk4_step_limit` give the linear step limit of the classical Runge-Kutta method about a
state; :func:`stable_step` measures the largest stable step on a whole manoeuvre by bisection
against an adaptive (CVODES) reference.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from chs_ocp.physics.model import Model
from chs_ocp.sim.simulate import Controls, SimOptions, simulate

__all__ = [
    "build_rootfinder",
    "jacobian_eigenvalues",
    "kinematic_guess",
    "rk4_step_limit",
    "solve_root",
    "stable_step",
    "steady_state",
    "trajectory_error",
]

#: CasADi rootfinder plugin of :func:`steady_state` and :func:`solve_root` by default:
#: SUNDIALS KINSOL, Newton with the exact Jacobian globalized by a line search.
ROOT_PLUGIN = "kinsol"


def build_rootfinder(
    residual: ca.Function, tol: float, max_iter: int, plugin: str = ROOT_PLUGIN
) -> ca.Function:
    """A CasADi rootfinder ``z = rf(z0, p)`` of ``residual(z, p) = 0``.

    Parameters
    ----------
    residual : casadi.Function
        Named ``residual(z, p) -> g`` with ``g`` of the size of ``z`` (a square system).
    tol : float
        Absolute tolerance on the residual (max-norm) [units of ``g``].
    max_iter : int
        Maximum number of Newton iterations.
    plugin : {"kinsol", "newton"}
        ``"kinsol"`` (default): Newton with a line search (the globalization that makes
        continuation from a nearby root robust); ``"newton"``: CasADi's full-step Newton.

    Returns
    -------
    casadi.Function
        Named after ``residual``; it does not raise when Newton fails to converge: the caller
        evaluates the residual (:func:`solve_root`).
    """
    opts: dict = {"abstol": tol, "max_iter": max_iter, "error_on_fail": False}
    if plugin == "kinsol":
        opts |= {"strategy": "linesearch", "print_level": 0}
    elif plugin != "newton":
        raise ValueError(f"plugin must be 'kinsol' or 'newton', got {plugin!r}")
    return ca.rootfinder(f"{residual.name()}_root", plugin, residual, opts)


def solve_root(
    rootfinder: ca.Function, residual: ca.Function, z0, p
) -> tuple[np.ndarray, float]:
    """Run a :func:`build_rootfinder` from ``z0`` and report the residual it reached.

    Parameters
    ----------
    rootfinder, residual : casadi.Function
        The rootfinder and its residual function ``g = residual(z, p)``.
    z0 : array_like, shape (nz,)
        Starting point.
    p : array_like, shape (np,)
        Parameters.

    Returns
    -------
    z : numpy.ndarray, shape (nz,)
        The last iterate (``z0`` if the iteration produced non-finite values).
    residual : float
        Max-norm of ``residual(z, p)`` (``inf`` if not finite).
    """
    start = np.asarray(z0, dtype=float).ravel()
    z = np.asarray(rootfinder(start, p), dtype=float).ravel()
    if not np.all(np.isfinite(z)):
        z = start
    g = np.asarray(residual(z, p), dtype=float).ravel()
    norm = float(np.max(np.abs(g), initial=0.0))
    return z, norm if math.isfinite(norm) else math.inf


def _velocity_indices(n_mbc: int) -> np.ndarray:
    """Indices of ``v_x, v_y, omega`` of every MBC in the state vector (3N,)."""
    return np.array([6 * j + k for j in range(n_mbc) for k in (3, 4, 5)])


def _dynamic_indices(model: Model) -> np.ndarray:
    """Indices of the states a steady state solves for: the velocities, and for a relaxed
    model the contact states (slips, filtered velocities, bristles) too."""
    return np.r_[_velocity_indices(model.n_mbc), np.arange(model.n_plant, model.nx)]


@functools.lru_cache(maxsize=64)
def _velocity_residual(model: Model) -> ca.Function:
    """``(g, dg/dv) = fn(v, pose, u)``: the rows of ``f`` of :func:`_dynamic_indices` and
    their Jacobian in those states (``v``; ``pose`` the others)."""
    idx = _dynamic_indices(model)
    pose_idx = np.setdiff1d(np.arange(model.nx), idx)
    v = ca.SX.sym("v", idx.size)
    pose = ca.SX.sym("pose", pose_idx.size)
    u = ca.SX.sym("u", model.nu)
    parts = [None] * model.nx
    for k, i in enumerate(idx):
        parts[i] = v[k]
    for k, i in enumerate(pose_idx):
        parts[i] = pose[k]
    xdot = model.dynamics()(ca.vertcat(*parts), u)
    g = xdot[idx.tolist()]
    return ca.Function(
        "velocity_residual",
        [v, pose, u],
        [g, ca.jacobian(g, v)],
        ["v", "pose", "u"],
        ["g", "dg_dv"],
    )


@functools.lru_cache(maxsize=64)
def _steady_root(model: Model, tol: float, max_iter: int) -> tuple[ca.Function, ca.Function]:
    """Residual ``g(v, [pose; u])`` of :func:`steady_state` and its rootfinder (built once)."""
    fn = _velocity_residual(model)
    n_v = _dynamic_indices(model).size
    v = ca.SX.sym("v", n_v)
    p = ca.SX.sym("p", model.nx - n_v + model.nu)
    pose, u = p[: model.nx - n_v], p[model.nx - n_v :]
    residual = ca.Function("steady", [v, p], [fn(v, pose, u)[0]], ["v", "p"], ["g"])
    return build_rootfinder(residual, tol, max_iter), residual


def kinematic_guess(model: Model, u) -> np.ndarray:
    """State of a straight train moving as the tracks command, without slip.

    Parameters
    ----------
    model : Model
        The model (its MBC treads ``B`` are used).
    u : array_like, shape (2N,)
        Track speeds ``[V_tR, V_tL]`` of every MBC [m/s].

    Returns
    -------
    numpy.ndarray, shape (6N,)
        :meth:`Model.initial_state` poses with every MBC at ``v_x = (V_tR + V_tL)/2``,
        ``v_y = 0`` and the kinematic yaw rate ``omega = (V_tR - V_tL)/B`` [rad/s].
    """
    track = np.asarray(u, dtype=float).reshape(model.nu)
    x = model.initial_state()
    for j, params in enumerate(model.params.mbcs):
        right, left = track[2 * j], track[2 * j + 1]
        x[6 * j + 3 : 6 * j + 6] = [0.5 * (right + left), 0.0, (right - left) / params.tread]
    return x


def steady_state(
    model: Model, u, guess=None, tol: float = 1e-10, max_iter: int = 50
) -> tuple[np.ndarray, float]:
    """Velocities at which the body accelerations vanish (CasADi rootfinder).

    Parameters
    ----------
    model : Model
        The model (smoothed or exact, see :meth:`Model.exact`). The exact model is smooth
        wherever no sliding speed is zero; at a sticking contact (a zero sliding speed with the
        force inside its Coulomb cone) there is no smooth root and the residual stays large.
    u : array_like, shape (2N,)
        Constant track speeds [m/s].
    guess : array_like, shape (nx,), optional
        Starting state; its poses are kept. Default :func:`kinematic_guess`. Continuation (the
        root of a nearby problem as the guess) makes the hard cases converge. A relaxed model
        solves for its contact states too (slips, filtered velocities, bristles: a sticking
        dolly's ``v_D = 0`` and its bristle load); from a plant state (6N) or no guess it
        starts from the seed formulation's root with each bristle carrying the seed's dolly
        friction.
    tol : float
        Stop when the max-norm of the velocity rows of ``xdot`` (relaxed: and of the contact
        states' rows) is below ``tol`` [m/s^2, rad/s^2; 1/s, m/s].
    max_iter : int
        Maximum number of Newton iterations.

    Returns
    -------
    x : numpy.ndarray, shape (nx,)
        The state with the steady velocities (the poses of ``guess``).
    residual : float
        Max-norm of the velocity rows of ``xdot(x, u)`` [m/s^2, rad/s^2]; the caller decides
        whether it is small enough (``residual <= tol`` when Newton converged).

    Notes
    -----
    The root is found by :func:`build_rootfinder` (CasADi ``rootfinder``, KINSOL: Newton with
    the exact Jacobian ``dg/dv`` and a line search), built once per ``(model, tol,
    max_iter)``. At a non-smooth point it stops without converging and the last iterate is
    returned with its residual.
    """
    track = np.asarray(u, dtype=float).reshape(model.nu)
    if model.relaxed and (guess is None or np.size(guess) == model.n_plant):
        x = _relaxed_guess(model, track, guess, tol, max_iter)
    else:
        x = kinematic_guess(model, track) if guess is None else np.array(guess, dtype=float)
    if x.shape != (model.nx,):
        raise ValueError(f"guess must have shape ({model.nx},), got {x.shape}")
    idx = _dynamic_indices(model)
    rootfinder, residual = _steady_root(model, float(tol), int(max_iter))
    x[idx], norm = solve_root(rootfinder, residual, x[idx], np.r_[np.delete(x, idx), track])
    return x, norm


def _relaxed_guess(model: Model, u: np.ndarray, guess, tol: float,
                   max_iter: int) -> np.ndarray:
    """Start of a relaxed model's :func:`steady_state`: the seed's steady velocities, the
    slips and filtered velocities at their fixed point, every bristle carrying the seed's
    dolly friction (``z = f_D / sigma0``)."""
    seed = model.seed()
    x_seed, _ = steady_state(seed, u, guess, tol, max_iter)
    x = model.extend(x_seed, u)
    outputs = seed.outputs()(x=x_seed, u=u)
    for k, name in enumerate(model.state_names):
        if k >= model.n_plant and name.startswith("z_"):
            x[k] = float(outputs[f"f_D_{name[2:]}"]) / model.params.formulation.rail_stiffness
    return x


def jacobian_eigenvalues(model: Model, x, u) -> np.ndarray:
    """Eigenvalues of the velocity block ``d(dv/dt)/dv`` of the Jacobian of ``f`` (relaxed:
    of the velocities and the extra contact states).

    For one MBC the pose does not enter the body accelerations, so these are the nonzero
    eigenvalues of the full ``df/dx``; the pose rows add zeros.

    Parameters
    ----------
    model : Model
        The model.
    x : array_like, shape (nx,)
        State.
    u : array_like, shape (2N,)
        Track speeds [m/s].

    Returns
    -------
    numpy.ndarray of complex, shape (3N,) (relaxed: 3N + the extra states)
        Eigenvalues [1/s].
    """
    state = np.asarray(x, dtype=float).reshape(model.nx)
    if model.relaxed:  # the velocities and the contact states: the rows with dynamics
        idx = np.r_[_velocity_indices(model.n_mbc), np.arange(model.n_plant, model.nx)]
        jac = np.asarray(model.functions().dynamics.jacobian()(state, u, 0)[0], dtype=float)
        return np.linalg.eigvals(jac[np.ix_(idx, idx)])
    idx = _velocity_indices(model.n_mbc)
    _, jac = _velocity_residual(model)(state[idx], np.delete(state, idx), u)
    return np.linalg.eigvals(np.asarray(jac, dtype=float))


def _rk4_amplification(z: complex) -> complex:
    """Stability function ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24`` of classical RK4."""
    return 1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0)))


def rk4_step_limit(eigenvalues) -> float:
    """Largest step ``h`` with ``|R(h lambda)| <= 1`` for every eigenvalue (RK4, linear).

    Parameters
    ----------
    eigenvalues : array_like of complex
        Eigenvalues of the Jacobian [1/s].

    Returns
    -------
    float
        Step limit [s]; ``2.785 / |lambda|`` for a real negative eigenvalue, ``inf`` if no
        eigenvalue limits the step (zero or with positive real part: unstable for every h,
        which the linear analysis cannot bound).

    Notes
    -----
    Along each ray ``h lambda`` the limit is the first crossing of ``|R| = 1`` beyond the
    origin, found by scanning and bisection in ``h |lambda|``.
    """
    limit = math.inf
    for lam in np.atleast_1d(np.asarray(eigenvalues, dtype=complex)):
        if lam.real >= 0.0 or abs(lam) == 0.0:
            continue
        direction = lam / abs(lam)
        radii = np.linspace(1e-6, 3.0, 3001)
        outside = np.abs(_rk4_amplification(radii * direction)) > 1.0 + 1e-12
        if not outside.any():
            continue
        hi = float(radii[int(np.argmax(outside))])
        lo = hi - (radii[1] - radii[0])
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if abs(_rk4_amplification(mid * direction)) <= 1.0 else (lo, mid)
        limit = min(limit, lo / abs(lam))
    return limit


def trajectory_error(x, x_ref) -> float:
    """Largest error of a trajectory relative to the range of each state of a reference.

    Parameters
    ----------
    x, x_ref : array_like, shape (n, nx)
        Trajectory and reference on the same time grid; a shorter ``x`` (a failed run) or a
        non-finite value gives ``inf``.

    Returns
    -------
    float
        ``max_k,c |x[k, c] - x_ref[k, c]| / max_k |x_ref[k, c]|`` over the components with a
        nonzero reference.
    """
    traj, ref = np.asarray(x, dtype=float), np.asarray(x_ref, dtype=float)
    if traj.shape != ref.shape or not np.all(np.isfinite(traj)):
        return math.inf
    scale = np.max(np.abs(ref), axis=0)
    used = scale > 0.0
    return float(np.max(np.abs(traj - ref)[:, used] / scale[used]))


def stable_step(
    model: Model,
    x0,
    controls: Controls,
    t_final: float,
    dt: float = 0.05,
    tol: float = 0.01,
    max_substeps: int = 1 << 16,
) -> tuple[float, float]:
    """Largest stable step of fixed-step RK4 on a manoeuvre, by bisection.

    RK4 runs with ``n`` steps of ``h = dt / n`` per control interval ``dt`` (so that the
    controls switch at the same times for every ``h``). A step is stable when the run
    completes and stays within ``tol`` of a CVODES reference (:func:`trajectory_error`, over
    the whole trajectory: catches blow-up, bounded chattering and drift). Assuming stability
    is monotone in ``h``, ``n`` is doubled from 1 until stable, then bisected.

    Parameters
    ----------
    model : Model
        The model (its smoothing scales set the stiffness).
    x0 : array_like, shape (6N,)
        Initial state.
    controls : array_like or callable
        Controls as for :func:`chs_ocp.sim.simulate.simulate` (held on every interval ``dt``).
    t_final : float
        Duration [s].
    dt : float
        Control and output interval [s]; the largest step tried.
    tol : float
        Allowed trajectory error relative to the reference ranges [-].
    max_substeps : int
        Give up (return ``h = 0``) if ``dt / max_substeps`` is still unstable.

    Returns
    -------
    h : float
        Largest stable step found, ``dt / n_min`` [s] (``dt`` itself is a lower bound when
        already stable).
    error : float
        Trajectory error at that step [-].
    """
    reference = simulate(
        model,
        x0,
        controls,
        t_final,
        dt=dt,
        method="cvodes",
        options=SimOptions(reltol=1e-10, abstol=1e-10, max_num_steps=100_000),
    )
    if not reference.success:
        raise RuntimeError(f"the CVODES reference failed: {reference.message}")

    def error(substeps: int) -> float:
        run = simulate(
            model, x0, controls, t_final, dt=dt, method="rk4", options=SimOptions(substeps=substeps)
        )
        return trajectory_error(run.x, reference.x)

    hi = 1
    errors = {hi: error(hi)}
    while errors[hi] > tol:
        if hi >= max_substeps:
            return 0.0, errors[hi]
        hi *= 2
        errors[hi] = error(hi)
    lo = hi // 2
    while hi - lo > 1 and hi > 1:
        mid = (lo + hi) // 2
        errors[mid] = error(mid)
        lo, hi = (lo, mid) if errors[mid] <= tol else (mid, hi)
    return dt / hi, errors[hi]
