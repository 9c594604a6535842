"""The model in path (Frenet) coordinates about a reference line or circle.

Per MBC the pose ``(X, Y, theta)`` is replaced by ``(s, e_y, e_psi)`` - arc length (MBC 1) or
arc spacing ``ds_i = s_{i-1} - s_i`` (MBC i >= 2), lateral offset (left positive) and heading
error - with the exact kinematics of a line or circle of curvature ``kappa``::

    ds/dt     = (v_x cos e_psi - v_y sin e_psi) / (1 - kappa e_y)
    de_y/dt   = v_x sin e_psi + v_y cos e_psi
    de_psi/dt = omega - kappa ds/dt

A trim is a rigid motion along the path, and the path is invariant under sliding along it,
so this model is time invariant for a circle too (in global coordinates the linearization
about a turn changes with the heading). The column of ``s_1`` is zero: the along-track
position is a pure output. The extra states of a relaxed model (track slips, lateral filters,
dolly bristles, :mod:`chs_ocp.physics.relaxed`) follow the 6N path coordinates unchanged.
:func:`path_dynamics` builds the model and its Jacobians; :func:`frenet_state` maps a global
state into these coordinates; :func:`path_states` names them.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from chs_ocp.control.trim import ReferencePath
from chs_ocp.physics.model import Model

__all__ = ["PATH_STATE_NAMES", "frenet_state", "path_dynamics", "path_state_names", "path_states"]

PATH_STATE_NAMES = ("s", "ey", "epsi", "vx", "vy", "omega")
"""Per-MBC path-coordinate state names (MBC i >= 2 has ``ds`` instead of ``s``)."""


def path_state_names(n_mbc: int) -> tuple[str, ...]:
    """Path-coordinate state names ``s_1, ey_1, epsi_1, vx_1, vy_1, omega_1, ds_2, ...``."""
    return tuple(
        f"{'ds' if (name == 's' and i > 1) else name}_{i}"
        for i in range(1, n_mbc + 1)
        for name in PATH_STATE_NAMES
    )


def path_states(model: Model) -> tuple[str, ...]:
    """Path-coordinate state names of a model (nx): :func:`path_state_names`, then the extra
    states of a relaxed model (``s_R_1, ..., vyf_1, ..., z_2, ...``) unchanged."""
    return (*path_state_names(model.n_mbc), *model.state_names[model.n_plant :])


@functools.lru_cache(maxsize=64)
def path_dynamics(model: Model, path: ReferencePath) -> ca.Function:
    """The model in path coordinates and its Jacobians (built once per model and path).

    Parameters
    ----------
    model : Model
        The model (N MBCs).
    path : ReferencePath
        Reference line or circle (curvature ``kappa``).

    Returns
    -------
    casadi.Function
        ``(zdot, A, B, C, D) = fn(z, u)``: ``zdot`` (nx,) the derivative of the state
        :func:`path_states`, ``A = dzdot/dz`` (nx, nx), ``B = dzdot/du`` (nx, 2N), and the
        Jacobians ``C``, ``D`` of the outputs ``[z; named model outputs]`` with respect to
        ``z`` and ``u``.
    """
    n, kappa = model.n_mbc, path.curvature
    z, u = ca.SX.sym("z", model.nx), ca.SX.sym("u", model.nu)
    arc, parts, rates = [], [], []
    for j in range(n):
        q, e_y, e_psi, vx, vy, om = (z[6 * j + k] for k in range(6))
        arc.append(q if j == 0 else arc[-1] - q)
        parts += [*path.pose(arc[j], e_y, e_psi), vx, vy, om]
        s_dot = (vx * ca.cos(e_psi) - vy * ca.sin(e_psi)) / (1.0 - kappa * e_y)
        rates.append([s_dot, vx * ca.sin(e_psi) + vy * ca.cos(e_psi), om - kappa * s_dot])
    extra = z[model.n_plant :]
    x = ca.vertcat(*parts, extra)
    xdot = model.dynamics()(x, u)
    zdot = []
    for j in range(n):
        along = rates[j][0] if j == 0 else rates[j - 1][0] - rates[j][0]
        zdot += [along, rates[j][1], rates[j][2], xdot[6 * j + 3 : 6 * j + 6]]
    zdot = ca.vertcat(*zdot, xdot[model.n_plant :])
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
    x : array_like, shape (nx,)
        Global state.

    Returns
    -------
    numpy.ndarray, shape (nx,)
        ``[s_1, ey_1, epsi_1, vx_1, vy_1, omega_1, ds_2, ...]`` (:func:`path_states`; the
        extra states of a relaxed model unchanged), spacings on a circle within half a turn.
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
