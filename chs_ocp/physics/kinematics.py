"""Kinematics of one MBC-Pig-Dolly link: closed-form loop closure (the seed's Chapter 3).

Geometry (SEED-NOTES.md)::

        MBC i+1                        Pig i                         MBC i
     +-----------+                                              +-----------+
     |   r_{i+1} |===D==========================================o    r_i    |  --> u_i
     +-----------+   dolly at r_{i+1} + e_D u_{i+1}        pin at r_i - e_r u_i

- MBC ``i``: centre ``r_i``, heading ``theta_i``, ``u_i = (cos, sin)``, ``n_i = (-sin, cos)``.
- Rear pin of MBC ``i``: ``P_i = r_i - e_r u_i``.
- Dolly of MBC ``i+1``: ``D = r_{i+1} + e_D u_{i+1}`` (prismatic coordinate ``e_D``).
- Pig ``i``: rigid bar of length ``L`` from ``D`` (rear) to ``P_i`` (front), heading
  ``theta_P`` (``u_P = (P_i - D)/L``), centre of mass at its midpoint.

Loop closure ``P_i - L u_P = D``: with ``(a, b)`` the pin in MBC ``i+1``'s frame,
``e_D = a - sqrt(L^2 - b^2)`` (the pig trails backwards). ``|b| >= L`` has no solution: the pin
is beyond the pig's reach; :func:`reach_ratio` measures it and the model reports it.

The accelerations of the pig and dolly that the seed derives by hand (eqs. 4.42-4.49) are the
second derivatives of these positions: they are produced here by CasADi as ``J qdd + Jdot qd``.
"""

from __future__ import annotations

import casadi as ca

#: Floor of ``L^2 - b^2`` relative to ``L^2``: keeps the loop closure finite (and its
#: derivative bounded) at and beyond the pig's reach, where the model reports an event.
_REACH_FLOOR = 1e-6


def unit(theta) -> ca.SX:
    """Unit vector ``(cos theta, sin theta)`` as a 2x1 SX."""
    return ca.vertcat(ca.cos(theta), ca.sin(theta))


def normal(theta) -> ca.SX:
    """Left normal ``(-sin theta, cos theta)`` as a 2x1 SX."""
    return ca.vertcat(-ca.sin(theta), ca.cos(theta))


def link_geometry(qa, qb, rear_pin_offset: float, pig_length: float) -> dict:
    """Closed-form loop closure of the link between MBC ``a`` (front) and MBC ``b`` (behind).

    Parameters
    ----------
    qa, qb : casadi.SX, shape (3,)
        Poses ``[X, Y, theta]`` of the front MBC (pin) and the rear MBC (dolly) [m, m, rad].
    rear_pin_offset : float
        ``e_r`` of the front MBC [m].
    pig_length : float
        ``L`` [m].

    Returns
    -------
    dict of casadi.SX
        ``e_D`` [m], ``theta_P`` [rad] (the heading of MBC ``b`` plus the pig's angle relative
        to it, so it does not wrap), ``pin``, ``dolly``, ``pig`` (2x1 positions [m]) and
        ``reach`` = ``|b| / L`` (>= 1 means the pin is out of reach; there the square root is
        floored so that no NaN reaches an integrator or optimizer between checks).
    """
    pin = qa[0:2] - rear_pin_offset * unit(qa[2])
    rel = pin - qb[0:2]
    a = ca.dot(rel, unit(qb[2]))
    b = ca.dot(rel, normal(qb[2]))
    e_d = a - ca.sqrt(ca.fmax(pig_length**2 - b**2, _REACH_FLOOR * pig_length**2))
    dolly = qb[0:2] + e_d * unit(qb[2])
    axis = pin - dolly
    relative = ca.atan2(ca.dot(axis, normal(qb[2])), ca.dot(axis, unit(qb[2])))
    return {
        "e_D": e_d,
        "theta_P": qb[2] + relative,  # continuous with the MBC headings (no 2 pi wrap)
        "pin": pin,
        "dolly": dolly,
        "pig": 0.5 * (pin + dolly),
        "reach": ca.fabs(b) / pig_length,
    }


def link_kinematics(rear_pin_offset: float, pig_length: float) -> ca.Function:
    """Positions, velocities and acceleration maps of a link's dependent coordinates.

    Parameters
    ----------
    rear_pin_offset : float
        ``e_r`` of the front MBC [m].
    pig_length : float
        ``L`` [m].

    Returns
    -------
    casadi.Function
        ``link_kinematics(q, qd)`` with ``q = [X_a, Y_a, theta_a, X_b, Y_b, theta_b]`` and
        ``qd`` its time derivative (global rates). Outputs: ``s`` (6), the dependent
        coordinates ``[e_D, theta_P, pig_x, pig_y, dolly_x, dolly_y]``; ``sd`` (6) their
        rates; ``J`` (6x6) = ds/dq; ``bias`` (6) = ``(dJ/dt) qd``, so that
        ``sdd = J qdd + bias``; ``reach`` = ``|b|/L``.
    """
    q = ca.SX.sym("q", 6)
    qd = ca.SX.sym("qd", 6)
    geo = link_geometry(q[0:3], q[3:6], rear_pin_offset, pig_length)
    s = ca.vertcat(geo["e_D"], geo["theta_P"], geo["pig"], geo["dolly"])
    jac = ca.jacobian(s, q)
    sd = ca.mtimes(jac, qd)
    bias = ca.jtimes(sd, q, qd)
    return ca.Function(
        "link_kinematics",
        [q, qd],
        [s, sd, jac, bias, geo["reach"]],
        ["q", "qd"],
        ["s", "sd", "J", "bias", "reach"],
    )
