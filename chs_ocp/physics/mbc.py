"""Rigid-body dynamics of one skid-steered MBC on flat ground (eqs. 4.24-4.29).

State of one MBC (DESIGN.md): ``[X, Y, theta, v_x, v_y, omega]`` - global position of the
geometric centre [m], heading [rad], body-frame velocity of the geometric centre [m/s] and
yaw rate [rad/s]. Input: ``[V_tR, V_tL]``, track speeds relative to the hull [m/s].

The seed writes Newton-Euler at the centre of gravity in the global frame (4.24-4.26) and
transfers the accelerations to the geometric centre (4.27-4.29). Here the same equations are
written in the body frame at the geometric centre, which gives a constant symmetric mass
matrix (the form the chain builder assembles)::

    [ m     0    -m e_y ] [dv_x/dt  ]   [ F_x + m omega v_y + m omega^2 e_x    ]
    [ 0     m     m e_x ] [dv_y/dt  ] = [ F_y - m omega v_x + m omega^2 e_y    ]
    [-m e_y m e_x  I_O  ] [domega/dt]   [ M_O - m omega (e_x v_x + e_y v_y)    ]

with ``I_O = I_G + m (e_x^2 + e_y^2)``, ``F`` the body-frame resultant and ``M_O`` the moment
about the geometric centre. The test suite checks it against 4.24-4.29 as printed.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from chs_ocp.config.params import MBCParams

STATE_NAMES = ("X", "Y", "theta", "vx", "vy", "omega")
"""Per-MBC state names; the model appends ``_i`` (1-based)."""
INPUT_NAMES = ("VtR", "VtL")
"""Per-MBC input names; the model appends ``_i`` (1-based)."""


def mass_matrix(mbc: MBCParams) -> np.ndarray:
    """Body-frame mass matrix of one MBC about its geometric centre.

    Parameters
    ----------
    mbc : MBCParams
        Mass ``m`` [kg], yaw inertia about the CG ``I_G`` [kg m^2], CG offsets [m].

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        Matrix multiplying ``[dv_x/dt, dv_y/dt, domega/dt]``.
    """
    m, ex, ey = mbc.mass, mbc.cg_offset_x, mbc.cg_offset_y
    inertia = mbc.yaw_inertia + m * (ex**2 + ey**2)
    return np.array([[m, 0.0, -m * ey], [0.0, m, m * ex], [-m * ey, m * ex, inertia]])


def inertial_forces(mbc: MBCParams, v) -> list:
    """Velocity-dependent (centripetal and Coriolis) terms, moved to the right-hand side.

    Parameters
    ----------
    mbc : MBCParams
        Mass and CG offsets.
    v : casadi.SX, shape (3,)
        ``[v_x, v_y, omega]``.

    Returns
    -------
    list of casadi.SX
        The three velocity terms of the right-hand side in the module docstring [N, N, N m].
    """
    m, ex, ey = mbc.mass, mbc.cg_offset_x, mbc.cg_offset_y
    vx, vy, om = v[0], v[1], v[2]
    return [
        m * om * vy + m * om**2 * ex,
        -m * om * vx + m * om**2 * ey,
        -m * om * (ex * vx + ey * vy),
    ]


def ground_wrench(mbc: MBCParams, forces: dict) -> list:
    """Body-frame resultant of the ground forces (sums below eq. 4.26).

    Parameters
    ----------
    mbc : MBCParams
        Tread ``B`` [m].
    forces : dict
        Outputs of :func:`chs_ocp.physics.terrain.track_forces` by name.

    Returns
    -------
    list of casadi.SX
        ``[F_x, F_y, M_O]``: ``F_R + F_L - R_R - R_L``, ``F_lat`` [N] and
        ``B/2 (F_R - F_L - R_R + R_L) + M_r`` [N m].
    """
    half = 0.5 * mbc.tread
    fx = forces["F_R"] + forces["F_L"] - forces["R_R"] - forces["R_L"]
    moment = half * (forces["F_R"] - forces["F_L"] - forces["R_R"] + forces["R_L"])
    return [fx, forces["F_lat"], moment + forces["M_r"]]


def pose_rates(theta, v) -> list:
    """Global rates of the pose ``[dX/dt, dY/dt, dtheta/dt]`` from body-frame velocities."""
    c, s = ca.cos(theta), ca.sin(theta)
    return [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]
