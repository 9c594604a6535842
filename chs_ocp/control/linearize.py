"""Linearization of the model (exact CasADi Jacobians) for classical control design.

:func:`linearize` gives the python-control ``StateSpace`` of ``xdot = f(x, u)`` about any
``(x, u)`` with labelled states, inputs and outputs (states, named model outputs and, with a
reference path, the path errors). :func:`path_error_model` linearizes about a trim
(:func:`chs_ocp.control.trim.trim`) in path (Frenet) coordinates
(:mod:`chs_ocp.control.pathcoords`), where a trim on a line or circle is time invariant.
:func:`run_linearize` trims, linearizes, analyses (:mod:`chs_ocp.control.linanalysis`) and
writes the models (:mod:`chs_ocp.control.linfile`).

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
import os
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import control
import numpy as np

from chs_ocp.control.linanalysis import (
    controllability,
    discretize,
    key_transfers,
    plot_key_transfers,
    stability,
)
from chs_ocp.control.linfile import load_linear_model, save_linear_model
from chs_ocp.control.pathcoords import (
    PATH_STATE_NAMES,
    frenet_state,
    path_dynamics,
    path_state_names,
    path_states,
)
from chs_ocp.control.trim import ReferencePath, Trim, trim
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result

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
    "path_states",
    "plot_key_transfers",
    "run_linearize",
    "save_linear_model",
    "stability",
]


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
    x : array_like, shape (nx,)
        State of the operating point (a relaxed model's extra states included).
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
        Continuous-time, A (nx, nx), B (nx, 2N), C (ny, nx), D (ny, 2N) from exact CasADi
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
        Names among :func:`path_states` and the model's named outputs (e.g.
        ``e_D_2``, the dolly position on MBC 2); default ``ey_i, epsi_i`` of every MBC
        (lateral offset [m], left positive, and heading error [rad]).
    name : str
        Name of the system.

    Returns
    -------
    control.StateSpace
        Continuous-time, states :func:`path_states` (nx: the 6N path coordinates, then a
        relaxed model's extra states), inputs the track speeds (2N). Time invariant on a
        circle as on a line (see :mod:`chs_ocp.control.pathcoords`).
    """
    states = path_states(model)
    if outputs is None:
        outputs = [f"{k}_{i}" for i in range(1, model.n_mbc + 1) for k in ("ey", "epsi")]
    rows = _select(outputs, (*states, *model.output_names))
    z = frenet_state(model, trim.path, trim.x)
    _, a, b, c, d = (np.asarray(v, dtype=float)
                     for v in path_dynamics(model, trim.path)(z, trim.u))
    return control.ss(a, b, c[rows], d[rows], states=list(states),
                      inputs=list(model.input_names), outputs=list(outputs), name=name)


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
    path_sys = path_error_model(model, tr, outputs=path_states(model))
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
