"""Linearization of the model (exact CasADi Jacobians) for classical control design.

:func:`linearize` gives the python-control ``StateSpace`` of ``xdot = f(x, u)`` about any
``(x, u)`` with labelled states, inputs and outputs (states, named model outputs and, with a
reference path, the path errors). :func:`path_error_model` linearizes about a trim
(:func:`chs_ocp.control.trim.trim`) in path (Frenet) coordinates: per MBC the pose ``(X, Y, theta)``
is replaced by ``(s, e_y, e_psi)`` - arc length (MBC 1) or arc spacing ``ds_i = s_{i-1} - s_i``
(MBC i >= 2), lateral offset (left positive) and heading error - with the exact kinematics
of a line or circle of curvature ``kappa``::

    ds/dt     = (v_x cos e_psi - v_y sin e_psi) / (1 - kappa e_y)
    de_y/dt   = v_x sin e_psi + v_y cos e_psi
    de_psi/dt = omega - kappa ds/dt

A trim is a rigid motion along the path, and the path is invariant under sliding along it,
so this model is time invariant for a circle too (in global coordinates the linearization
about a turn changes with the heading). The column of ``s_1`` is zero: the along-track
position is a pure output.

Near-straight caveat. At straight running every lateral sliding speed ``v_y + omega x`` under
the tracks is zero, which is where the smoothed Coulomb friction ``erf(sqrt(pi)/2 v/eps)`` is
viscous: its slope is ``1/eps``. Hence the turning-resistance derivative
``d(M_r)/d(omega) = -mu_y int x^2 p(x) dx / eps`` (``-mu_y W l^2 / (12 eps)`` for one MBC with
the CG at its centre) and the yaw-damping entry ``A[omega, omega]`` = that over the yaw
inertia plus an eps-independent track-slip part: the yaw pole of the linear model scales
like ``1/eps``. The exact (Coulomb) model has no derivative there at all (it sticks below
a yaw-moment threshold, docs/smoothing_study.md); the linear model about straight running is
a model of the smoothed plant and is only as good as the smoothing scale is physical.
"""

from __future__ import annotations

import functools
import io
import json
import os
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import control
import numpy as np
import scipy.io
import scipy.linalg

from chs_ocp.control.trim import ReferencePath, Trim, trim
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result, atomic_write_bytes, atomic_write_json, to_jsonable

__all__ = [
    "PATH_STATE_NAMES",
    "controllability",
    "discretize",
    "frenet_state",
    "key_transfers",
    "linearize",
    "load_linear_model",
    "path_error_model",
    "path_state_names",
    "plot_key_transfers",
    "run_linearize",
    "save_linear_model",
    "stability",
]

PATH_STATE_NAMES = ("s", "ey", "epsi", "vx", "vy", "omega")
"""Per-MBC path-coordinate state names (MBC i >= 2 has ``ds`` instead of ``s``)."""


def path_state_names(n_mbc: int) -> tuple[str, ...]:
    """Path-coordinate state names ``s_1, ey_1, epsi_1, vx_1, vy_1, omega_1, ds_2, ...``."""
    return tuple(
        f"{'ds' if (name == 's' and i > 1) else name}_{i}"
        for i in range(1, n_mbc + 1)
        for name in PATH_STATE_NAMES
    )


def _path_errors(n_mbc: int, path: ReferencePath, x) -> tuple[list, list]:
    """Names and expressions ``s_i, ey_i, epsi_i`` of every MBC's pose on ``path``."""
    names, values = [], []
    for j in range(n_mbc):
        coords = path.coordinates(x[6 * j], x[6 * j + 1], x[6 * j + 2])
        names += [f"{k}_{j + 1}" for k in ("s", "ey", "epsi")]
        values += list(coords)
    return names, values


@functools.lru_cache(maxsize=64)
def _jacobians(model: Model, path: ReferencePath | None) -> tuple[ca.Function, tuple[str, ...]]:
    """``(A, B, y, C, D) = fn(x, u)`` for every nameable output ``y``, and the names."""
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    xdot = model.dynamics()(x, u)
    outs = model.outputs()(x, u)
    names = [*model.state_names, *model.output_names]
    values = [x, *outs]
    if path is not None:
        path_names, path_values = _path_errors(model.n_mbc, path, x)
        names += path_names
        values += path_values
    y = ca.vertcat(*values)
    fn = ca.Function(
        "linearization",
        [x, u],
        [ca.jacobian(xdot, x), ca.jacobian(xdot, u), y, ca.jacobian(y, x), ca.jacobian(y, u)],
        ["x", "u"],
        ["A", "B", "y", "C", "D"],
    )
    return fn, tuple(names)


def _select(names: Sequence[str], available: Sequence[str]) -> list[int]:
    """Row indices of ``names`` in ``available``, with an error naming the unknown ones."""
    index = {name: k for k, name in enumerate(available)}
    unknown = [name for name in names if name not in index]
    if unknown:
        raise ValueError(f"unknown outputs {unknown}; available: {', '.join(available)}")
    return [index[name] for name in names]


def linearize(
    model: Model,
    x,
    u,
    outputs: Sequence[str] | None = None,
    path: ReferencePath | None = None,
    name: str = "chs",
) -> control.StateSpace:
    """Linear model ``dx' = A dx + B du``, ``dy = C dx + D du`` about ``(x, u)``.

    Parameters
    ----------
    model : Model
        The model (smoothed or exact; the exact one is not differentiable at zero sliding
        speeds).
    x : array_like, shape (6N,)
        State of the operating point.
    u : array_like, shape (2N,)
        Track speeds of the operating point [m/s].
    outputs : sequence of str, optional
        Output names: state names (``theta_2``), named model outputs (``M_r_1``) and, with
        ``path``, the path coordinates ``s_i, ey_i, epsi_i`` [m, m, rad]. Default: every
        state, then (with ``path``) ``ey_i, epsi_i`` of every MBC.
    path : ReferencePath, optional
        Reference line or circle of the path-error outputs (global-coordinate model; about
        a turn it holds at the heading of ``x`` only, see :func:`path_error_model`).
    name : str
        Name of the system.

    Returns
    -------
    control.StateSpace
        Continuous-time, A (6N, 6N), B (6N, 2N), C (ny, 6N), D (ny, 2N) from exact CasADi
        Jacobians, labelled with the model's state, input and output names.
    """
    fn, available = _jacobians(model, path)
    if outputs is None:
        outputs = list(model.state_names)
        if path is not None:
            outputs += [f"{k}_{i}" for i in range(1, model.n_mbc + 1) for k in ("ey", "epsi")]
    rows = _select(outputs, available)
    a, b, _, c, d = (np.asarray(v, dtype=float) for v in fn(x, u))
    return control.ss(a, b, c[rows], d[rows], states=list(model.state_names),
                      inputs=list(model.input_names), outputs=list(outputs), name=name)


@functools.lru_cache(maxsize=64)
def _path_dynamics(model: Model, path: ReferencePath) -> ca.Function:
    """``(zdot, A, B) = fn(z, u)``: the model in path coordinates and its Jacobians."""
    n, kappa = model.n_mbc, path.curvature
    z, u = ca.SX.sym("z", model.nx), ca.SX.sym("u", model.nu)
    arc, parts, rates = [], [], []
    for j in range(n):
        q, e_y, e_psi, vx, vy, om = (z[6 * j + k] for k in range(6))
        arc.append(q if j == 0 else arc[-1] - q)
        parts += [*path.pose(arc[j], e_y, e_psi), vx, vy, om]
        s_dot = (vx * ca.cos(e_psi) - vy * ca.sin(e_psi)) / (1.0 - kappa * e_y)
        rates.append([s_dot, vx * ca.sin(e_psi) + vy * ca.cos(e_psi), om - kappa * s_dot])
    x = ca.vertcat(*parts)
    xdot = model.dynamics()(x, u)
    zdot = []
    for j in range(n):
        along = rates[j][0] if j == 0 else rates[j - 1][0] - rates[j][0]
        zdot += [along, rates[j][1], rates[j][2], xdot[6 * j + 3 : 6 * j + 6]]
    zdot = ca.vertcat(*zdot)
    y = ca.vertcat(z, *model.outputs()(x, u))
    return ca.Function("path_dynamics", [z, u], [zdot, ca.jacobian(zdot, z), ca.jacobian(zdot, u),
                                                 ca.jacobian(y, z), ca.jacobian(y, u)],
                       ["z", "u"], ["zdot", "A", "B", "C", "D"])


def frenet_state(model: Model, path: ReferencePath, x) -> np.ndarray:
    """Path-coordinate state of a global state (the inverse of the map of the path model).

    Parameters
    ----------
    model : Model
        The model (N MBCs).
    path : ReferencePath
        Reference line or circle.
    x : array_like, shape (6N,)
        Global state.

    Returns
    -------
    numpy.ndarray, shape (6N,)
        ``[s_1, ey_1, epsi_1, vx_1, vy_1, omega_1, ds_2, ...]`` (:func:`path_state_names`),
        spacings on a circle within half a turn.
    """
    state = np.asarray(x, dtype=float).reshape(model.nx)
    z = state.copy()
    previous = None
    for j in range(model.n_mbc):
        s, e_y, e_psi = (float(v) for v in path.coordinates(*state[6 * j : 6 * j + 3]))
        z[6 * j : 6 * j + 3] = [s if j == 0 else float(path.arc_difference(previous, s)), e_y,
                                e_psi]
        previous = s
    return z


def path_error_model(
    model: Model, trim: Trim, outputs: Sequence[str] | None = None, name: str = "chs_path"
) -> control.StateSpace:
    """Linear model in path coordinates about a trim on its line or circle.

    Parameters
    ----------
    model : Model
        The model of the trim.
    trim : Trim
        Steady motion (:func:`chs_ocp.control.trim.trim`); its ``path`` is the reference.
    outputs : sequence of str, optional
        Names among :func:`path_state_names` and the model's named outputs (e.g.
        ``e_D_2``, the dolly position on MBC 2); default ``ey_i, epsi_i`` of every MBC
        (lateral offset [m], left positive, and heading error [rad]).
    name : str
        Name of the system.

    Returns
    -------
    control.StateSpace
        Continuous-time, states :func:`path_state_names` (6N), inputs the track speeds (2N).
        Time invariant on a circle as on a line (see the module docstring).
    """
    states = path_state_names(model.n_mbc)
    if outputs is None:
        outputs = [f"{k}_{i}" for i in range(1, model.n_mbc + 1) for k in ("ey", "epsi")]
    rows = _select(outputs, (*states, *model.output_names))
    z = frenet_state(model, trim.path, trim.x)
    _, a, b, c, d = (np.asarray(v, dtype=float)
                     for v in _path_dynamics(model, trim.path)(z, trim.u))
    return control.ss(a, b, c[rows], d[rows], states=list(states),
                      inputs=list(model.input_names), outputs=list(outputs), name=name)


def discretize(sys: control.StateSpace, dt: float) -> control.StateSpace:
    """Zero-order-hold discretization (the input is held over ``dt``, as in the simulator).

    Parameters
    ----------
    sys : control.StateSpace
        Continuous-time system.
    dt : float
        Sample time [s].

    Returns
    -------
    control.StateSpace
        Discrete-time system with the same labels, named ``<name>_zoh``.
    """
    return control.sample_system(sys, dt, method="zoh", name=f"{sys.name}_zoh")


def controllability(sys: control.StateSpace, tol: float = 1e-9) -> dict:
    """Controllability by the PBH test, and the Gramian when the system is stable.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous-time system (n states, m inputs).
    tol : float
        A mode is uncontrollable when ``sigma_min([A - lambda I, B]) <= tol * ||[A, B]||``.

    Returns
    -------
    dict
        ``n``; ``rank`` (n minus the uncontrollable modes); ``uncontrollable`` (their
        eigenvalues as ``[re, im]``); ``min_pbh`` (smallest relative PBH singular value, a
        distance to uncontrollability); ``gramian_eigenvalues`` (of the infinite-horizon
        Gramian ``A W + W A' + B B' = 0``, ascending) or None if ``A`` is not Hurwitz
        (integrators of the path coordinates).
    """
    a, b = np.asarray(sys.A), np.asarray(sys.B)
    n = a.shape[0]
    scale = np.linalg.norm(np.hstack([a, b]), 2)
    eig = np.linalg.eigvals(a)
    pbh = np.array([
        np.linalg.svd(np.hstack([a - lam * np.eye(n), b]), compute_uv=False)[-1] for lam in eig
    ]) / scale
    bad = pbh <= tol
    gram = None
    if np.all(eig.real < 0):
        w = scipy.linalg.solve_continuous_lyapunov(a, -b @ b.T)
        gram = np.sort(np.linalg.eigvalsh(0.5 * (w + w.T))).tolist()
    return {
        "n": n,
        "rank": int(n - bad.sum()),
        "uncontrollable": [[float(v.real), float(v.imag)] for v in eig[bad]],
        "min_pbh": float(pbh.min()),
        "gramian_eigenvalues": gram,
    }


def stability(sys: control.StateSpace) -> dict:
    """Poles, their damping, and whether the system is (marginally) stable.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous- or discrete-time system.

    Returns
    -------
    dict
        ``poles`` as ``[re, im]`` [1/s, or z-plane for a discrete system], sorted by real
        part; ``damping`` and ``natural_frequency`` [rad/s] (``control.damp``);
        ``max_real`` (continuous) or ``max_abs`` (discrete); ``stable``: all poles strictly
        inside the stability region.
    """
    poles = sys.poles()
    order = np.argsort(poles.real)
    wn, zeta, _ = control.damp(sys, doprint=False)
    out = {
        "poles": [[float(p.real), float(p.imag)] for p in poles[order]],
        "damping": [float(v) for v in np.asarray(zeta)[order]],
        "natural_frequency": [float(v) for v in np.asarray(wn)[order]],
    }
    if sys.isdtime():
        out["max_abs"] = float(np.max(np.abs(poles)))
        out["stable"] = out["max_abs"] < 1.0
    else:
        out["max_real"] = float(np.max(poles.real))
        out["stable"] = out["max_real"] < 0.0
    return out


def save_linear_model(
    sys: control.StateSpace,
    stem: str | os.PathLike,
    x0,
    u0,
    metadata: dict | None = None,
) -> tuple[Path, Path]:
    """Write a linear model to ``<stem>.mat`` (MATLAB, scipy.io) and ``<stem>.json``.

    Parameters
    ----------
    sys : control.StateSpace
        The model (``dt = 0`` continuous time).
    stem : str or path-like
        Path without suffix; the directory is created.
    x0 : array_like, shape (n,)
        Operating-point state, in the coordinates of ``sys``.
    u0 : array_like, shape (m,)
        Operating-point input [m/s].
    metadata : dict, optional
        JSON-able extras (trim, model parameters); stored in the JSON file only.

    Returns
    -------
    tuple of Path
        The ``.mat`` and ``.json`` files (each written atomically).

    Notes
    -----
    Both files hold ``A, B, C, D, dt, state_names, input_names, output_names, x0, u0``; in
    the ``.mat`` file the names are cell arrays of strings.
    """
    base = Path(stem)
    base.parent.mkdir(parents=True, exist_ok=True)
    dt = 0.0 if sys.isctime() else float(sys.dt)
    data = {
        "A": np.asarray(sys.A), "B": np.asarray(sys.B),
        "C": np.asarray(sys.C), "D": np.asarray(sys.D), "dt": dt,
        "x0": np.asarray(x0, dtype=float), "u0": np.asarray(u0, dtype=float),
    }
    names = {"state_names": sys.state_labels, "input_names": sys.input_labels,
             "output_names": sys.output_labels}
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {**data, **{k: np.array(v, dtype=object) for k, v in names.items()}})
    mat = atomic_write_bytes(base.with_suffix(".mat"), buffer.getvalue())
    record = {"name": sys.name, **data, **names, "metadata": metadata or {}}
    path = atomic_write_json(base.with_suffix(".json"), to_jsonable(record))
    return mat, path


def load_linear_model(path: str | os.PathLike) -> tuple[control.StateSpace, dict]:
    """Read a ``.json`` file of :func:`save_linear_model`.

    Parameters
    ----------
    path : str or path-like
        The JSON file.

    Returns
    -------
    sys : control.StateSpace
        The labelled system.
    record : dict
        Everything in the file (``x0``, ``u0``, ``metadata``, ...).
    """
    record = json.loads(Path(path).read_text())
    dt = record["dt"] or 0
    matrices = [np.array(record[k], dtype=float).reshape(shape) for k, shape in (
        ("A", (len(record["state_names"]),) * 2),
        ("B", (len(record["state_names"]), len(record["input_names"]))),
        ("C", (len(record["output_names"]), len(record["state_names"]))),
        ("D", (len(record["output_names"]), len(record["input_names"]))),
    )]
    sys = control.ss(*matrices, dt, states=record["state_names"], inputs=record["input_names"],
                     outputs=record["output_names"], name=record["name"])
    return sys, record



def key_transfers(sys: control.StateSpace, mbc: int = 1) -> control.StateSpace:
    """Track-speed difference of one MBC to its yaw rate and lateral offset.

    Parameters
    ----------
    sys : control.StateSpace
        :func:`path_error_model` (any outputs).
    mbc : int
        1-based MBC index.

    Returns
    -------
    control.StateSpace
        Input ``dV_i`` (``VtR_i += dV/2``, ``VtL_i -= dV/2``) [m/s]; outputs ``omega_i``
        [rad/s] and ``ey_i`` [m].
    """
    names = list(sys.state_labels)
    b = np.asarray(sys.B)
    right, left = (list(sys.input_labels).index(f"Vt{k}_{mbc}") for k in ("R", "L"))
    rows = [names.index(f"omega_{mbc}"), names.index(f"ey_{mbc}")]
    return control.ss(sys.A, 0.5 * (b[:, [right]] - b[:, [left]]), np.eye(len(names))[rows],
                      0, states=names, inputs=[f"dV_{mbc}"],
                      outputs=[f"omega_{mbc}", f"ey_{mbc}"], name=f"{sys.name}_dV{mbc}")


def plot_key_transfers(sys: control.StateSpace, out_dir: str | os.PathLike, stem: str,
                       t_step: float = 10.0) -> list[Path]:
    """Bode and step plots (PNG) of :func:`key_transfers` of MBC 1.

    Parameters
    ----------
    sys : control.StateSpace
        :func:`path_error_model`.
    out_dir : str or path-like
        Directory of the PNG files.
    stem : str
        File name prefix.
    t_step : float
        Step-response horizon [s].

    Returns
    -------
    list of Path
        ``<stem>_bode.png`` and ``<stem>_step.png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    key = key_transfers(sys)
    omega = np.logspace(-3, 3, 600)
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for k, label in enumerate(("omega_1 [rad/s]", "ey_1 [m]")):
        resp = control.frequency_response(key[k, 0], omega)
        mag, phase = np.abs(resp.complex).ravel(), np.unwrap(np.angle(resp.complex).ravel())
        axes[0].loglog(omega, mag, label=f"dV_1 -> {label}")
        axes[1].semilogx(omega, np.degrees(phase), label=f"dV_1 -> {label}")
    axes[0].set_ylabel("magnitude [per m/s]")
    axes[1].set_ylabel("phase [deg]")
    axes[1].set_xlabel("frequency [rad/s]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    axes[0].set_title(f"{sys.name}: track-speed difference of MBC 1")
    bode = out / f"{stem}_bode.png"
    fig.savefig(bode, dpi=110, bbox_inches="tight")
    plt.close(fig)
    t = np.linspace(0.0, t_step, 1001)
    resp = control.forced_response(key, t, 0.01 * np.ones_like(t))
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for k, label in enumerate(("omega_1 [rad/s]", "ey_1 [m]")):
        axes[k].plot(t, resp.outputs[k])
        axes[k].set_ylabel(label)
        axes[k].grid(True, alpha=0.3)
    axes[0].set_title(f"{sys.name}: response to a 0.01 m/s step of dV_1 (linear)")
    axes[1].set_xlabel("t [s]")
    step = out / f"{stem}_step.png"
    fig.savefig(step, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [bode, step]


def run_linearize(
    model: Model, speed: float, radius: float, out_dir: str | os.PathLike, dt: float = 0.05
) -> Result:
    """Trim, linearize (global and path coordinates, continuous and ZOH), analyse and write.

    Parameters
    ----------
    model : Model
        The model.
    speed : float
        Path speed [m/s].
    radius : float
        Signed turn radius [m] (inf: straight).
    out_dir : str or path-like
        Writes ``linear_global.{mat,json}``, ``linear_path.{mat,json}``,
        ``linear_path_zoh.{mat,json}``, ``key_bode.png``, ``key_step.png``, and the result
        (``result.npz``, ``summary.json``).
    dt : float
        ZOH sample time [s].

    Returns
    -------
    Result
        ``kind="linearization"``: one sample (the trim state and input, its named
        outputs); ``metrics``: path-model poles, damping, controllability, trim residual;
        ``metadata``: the trim and the files written.
    """
    tr = trim(model, speed, radius)
    out = Path(out_dir)
    glob = linearize(model, tr.x, tr.u, path=tr.path, name="chs_global")
    path_sys = path_error_model(model, tr, outputs=path_state_names(model.n_mbc))
    z0 = frenet_state(model, tr.path, tr.x)
    meta = {"trim": tr.to_dict(), "model": model.params.to_dict()}
    files = [*save_linear_model(glob, out / "linear_global", tr.x, tr.u, meta),
             *save_linear_model(path_sys, out / "linear_path", z0, tr.u, meta),
             *save_linear_model(discretize(path_sys, dt), out / "linear_path_zoh", z0, tr.u,
                                meta),
             *plot_key_transfers(path_sys, out, "key")]
    outputs = {k: np.atleast_1d(float(v)) for k, v in model.outputs()(x=tr.x, u=tr.u).items()}
    result = Result(
        t=np.zeros(1), x=tr.x[None, :], u=tr.u[None, :], state_names=model.state_names,
        input_names=model.input_names, outputs=outputs, success=True, kind="linearization",
        metrics={"path_model": stability(path_sys),
                 "controllability": controllability(path_sys),
                 "trim_residual": tr.residual},
        stats={"dt_zoh": dt},
        metadata={**meta, "files": [p.name for p in files]},
    )
    result.save(out)
    return result
