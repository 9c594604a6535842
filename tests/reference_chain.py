"""An independent reference of the MBC-Pig-Dolly chain with friction, for the tests only.

Written from the seed's free-body description (sec. 4.1-4.4) and nothing else: it shares no
code and no derivation with ``chs_ocp.physics.chain``, ``kinematics``, ``mbc``, ``terrain`` or
``smooth`` (it reads only the parameter values of a ``ModelParams``). Where the package works
in minimal coordinates (6N MBC states, pig and dolly from the closed-form loop closure, the
unknowns of one banded system), this reference works in **maximal coordinates**:

- every MBC, pig and dolly is a planar rigid body with its own ``(x, y, theta)`` at its centre
  of mass and the constant mass matrix ``diag(m, m, I)`` (the MBC's centre of mass may sit at
  the CG offset ``(e_x, e_y)`` from its geometric centre);
- the pin of pig i at MBC i, the pin of pig i at dolly i+1, the dolly on the axis of MBC i+1
  and the dolly's heading (equal to its MBC's) are holonomic constraints ``c(q) = 0`` whose
  Lagrange multipliers are the pin forces ``F_PM``, ``F_DP``, the normal force ``N`` and the
  torque ``T`` of eqs. 4.30-4.41: ``M qdd = Q + J^T lambda`` and ``J qdd = -(dJ/dt) qd``,
  with the Jacobians and the velocity terms written out by hand for points on bodies;
- the dolly friction ``f = sign(v_D) mu(e_D) (|N| + (m_D + m_P/2) g)`` (4.36-4.37,
  4.39-4.40) acts on the dolly along ``-u`` and on its MBC along ``+u`` at the dolly; ``|N|``
  is resolved by enumerating the signs of every normal force as the seed does (end of 4.3):
  every pattern is solved and all consistent ones are returned;
- the track-terrain forces are adaptive quadratures (``scipy.integrate.quad``) of the
  seed's integrals: the pressure of 4.2-4.11 with the vertical loads of the pig (half its
  weight at the rear pin) and of the dolly (its weight and half a pig at ``e_D``), the
  traction 4.12-4.16 with the slip 4.14 and shear displacement 4.15, the resistance 4.18,
  the lateral resistance 4.19-4.20 and the turning moment 4.21 split at the instantaneous
  centre 4.22.

A ``Smoothing`` with non-zero scales replaces the signs by the package's documented smooth
sign ``erf(sqrt(pi)/2 v / eps)`` (README, "smooth sign/abs"), ``|N|`` by ``N sign(N)``, the
slip denominator ``|V_t|`` by ``sqrt(V_t^2 + eps^2)`` and the shear direction ``sign(V_t)``
of 4.15 by a blend of the forward and reverse integrals (README, "Errata"); the ``|N|``
problem is then solved by a root finder to convergence, and the lateral integrals are still
adaptive quadratures. It is the reference of the smoothed model; with zero scales it is the
seed's exact model.

The end-zone friction ``mu(e)`` (sec. 4.4, Fig. 4.8 missing) is the project's documented
form (README, "Errata"): ``mu + (mu_end - mu) (exp(-k (e - e_min)/w) + exp(-k (e_max - e)/w))``
with ``k = ln 100``, for dollies inside their travel.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import quad
from scipy.optimize import fsolve
from scipy.special import erf

G = 9.80665
"""Standard gravity [m/s^2] (the value of the package's model files)."""
QUAD = {"epsabs": 1e-8, "epsrel": 1e-13, "limit": 500}
"""Adaptive quadrature: 1e-13 relative, 1e-8 absolute (N, N m: forces are ~1e4 N)."""


@dataclass(frozen=True)
class Smoothing:
    """Scales of the smooth sign (0: exact). velocity, dolly_velocity [m/s]; force [N]."""

    velocity: float = 0.0
    force: float = 0.0
    dolly_velocity: float = 0.0


def sgn(v: float, eps: float) -> float:
    """Exact sign (``eps = 0``) or the smooth ``erf(sqrt(pi)/2 v/eps)``."""
    return float(np.sign(v)) if eps == 0.0 else float(erf(0.5 * math.sqrt(math.pi) * v / eps))


def rot(theta: float) -> np.ndarray:
    """Rotation matrix of a planar body."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def perp(a: np.ndarray) -> np.ndarray:
    """``z x a`` for a planar vector."""
    return np.array([-a[1], a[0]])


def cross(a: np.ndarray, b: np.ndarray) -> float:
    """z component of ``a x b``."""
    return float(a[0] * b[1] - a[1] * b[0])


# --------------------------------------------------------------------------- track forces
@dataclass(frozen=True)
class LinePressure:
    """Pressure of each track, ``sigma(x) = a + b x`` [Pa] (eqs. 4.10-4.11)."""

    right: tuple[float, float]
    left: tuple[float, float]


def seed_pressure(mbc, loads: list[tuple[float, float]]) -> LinePressure:
    """Eqs. 4.2-4.11 with the hitch heights zero (assumption (2) of sec. 4.3).

    ``loads`` are vertical pin forces ``(F_z, x)`` on the MBC, upward positive, at body
    position x [m]; the front pin of the seed is the dolly (``e_f = e_D``), the rear pin is at
    ``x = -e_r``. The seed's 4.4 writes ``-F_fz e_f + F_rz e_r``: both are ``-F_z x`` here.
    """
    length, width, tread = mbc.track_length, mbc.track_width, mbc.tread
    weight = mbc.mass * G
    vertical = weight - sum(fz for fz, _ in loads)
    moment = weight * mbc.cg_offset_x - sum(fz * x for fz, x in loads)
    p_front = vertical / length + 6.0 / length**2 * moment  # 4.5
    p_rear = vertical / length - 6.0 / length**2 * moment  # 4.6
    slope, mean = (p_front - p_rear) / length, 0.5 * (p_front + p_rear)  # 4.2
    couple = weight * mbc.cg_offset_y / tread  # 4.8-4.9: P_L = -P_R
    right = (mean / (2 * width) - couple / (length * width), slope / (2 * width))  # 4.10
    left = (mean / (2 * width) + couple / (length * width), slope / (2 * width))  # 4.11
    return LinePressure(right=right, left=left)


def traction(terrain, mbc, sigma, vt: float, v: float, eps: float) -> float:
    """Tractive effort of one track (eqs. 4.12-4.16), by adaptive quadrature.

    Exact: ``|i| = |1 - V/V_t|`` (4.14) and ``j = |i| (l/2 - sign(V_t) x)`` (4.15). Smoothed:
    ``|i| = |V_t - V| / sqrt(V_t^2 + eps^2)`` and the two shear directions blended with the
    smooth sign of ``V_t``.
    """
    length, width = mbc.track_length, mbc.track_width
    tan_phi = math.tan(math.radians(terrain.friction_angle_deg))
    denominator = abs(vt) if eps == 0.0 else math.hypot(vt, eps)
    slip = abs(vt - v) / denominator if denominator else math.inf  # V_t = 0: 4.17

    def shear(direction: float) -> float:
        def integrand(x: float) -> float:
            j = slip * (0.5 * length - direction * x)
            tau_max = terrain.cohesion + (sigma[0] + sigma[1] * x) * tan_phi  # 4.1
            return tau_max * -math.expm1(-j / terrain.shear_modulus)

        return quad(integrand, -0.5 * length, 0.5 * length, **QUAD)[0]

    blend = sgn(vt, eps)
    if eps == 0.0:
        integral = shear(blend)
    else:
        integral = 0.5 * (1 + blend) * shear(1.0) + 0.5 * (1 - blend) * shear(-1.0)
    return math.copysign(1.0, vt - v) * width * integral if vt != v else 0.0


def resistance(terrain, mbc, sigma, v: float, eps: float) -> float:
    """Longitudinal resistance of one track (eq. 4.18), opposing the ground speed ``V``."""
    length, width = mbc.track_length, mbc.track_width
    load = width * quad(lambda x: sigma[0] + sigma[1] * x, -0.5 * length, 0.5 * length,
                        **QUAD)[0]
    return sgn(v, eps) * terrain.mu_x * load


def lateral(terrain, mbc, pressure: LinePressure, vy: float, omega: float, eps: float):
    """Lateral resistance and turning moment (eqs. 4.19-4.22), by adaptive quadrature.

    Exact: the seed's piecewise integrals about the instantaneous centre ``d = -v_y/omega``
    clamped to the track (4.20-4.22). Smoothed: ``-int f(x) sign(v_y + omega x) dx`` and its
    moment with the smooth sign, which the exact form is the ``eps -> 0`` limit of.
    """
    width, half = mbc.track_width, 0.5 * mbc.track_length

    def f(x: float) -> float:  # f_R + f_L, eq. 4.19
        s_r = pressure.right[0] + pressure.right[1] * x
        s_l = pressure.left[0] + pressure.left[1] * x
        return terrain.mu_y * width * (s_r + s_l)

    if eps == 0.0:
        if omega == 0.0:
            total = quad(f, -half, half, **QUAD)[0]
            return -math.copysign(1.0, vy) * total if vy else 0.0, 0.0
        d = min(max(-vy / omega, -half), half)  # 4.22
        s = math.copysign(1.0, omega)

        def split(g):
            return quad(g, -half, d, **QUAD)[0] - quad(g, d, half, **QUAD)[0]

        return s * split(f), s * split(lambda x: x * f(x))  # 4.20, 4.21
    # the smooth sign turns over within a few eps / |omega| of the instantaneous centre
    centre = -vy / omega if omega else math.inf
    turnover = 5.0 * eps / abs(omega) if omega else 0.0
    points = [c for c in (centre - turnover, centre, centre + turnover) if abs(c) < half]
    force = -quad(lambda x: f(x) * sgn(vy + omega * x, eps), -half, half,
                  points=points or None, **QUAD)[0]
    moment = -quad(lambda x: x * f(x) * sgn(vy + omega * x, eps), -half, half,
                   points=points or None, **QUAD)[0]
    return force, moment


def ground_forces(terrain, mbc, pressure: LinePressure, v_body, vt, eps: float) -> dict:
    """Track-terrain forces of one MBC at body-frame velocity ``[v_x, v_y, omega]`` of its
    geometric centre and track speeds ``[V_tR, V_tL]`` (sums below eq. 4.26)."""
    vx, vy, om = v_body
    half_tread = 0.5 * mbc.tread
    v_r, v_l = vx + om * half_tread, vx - om * half_tread  # 4.12 text
    out = {
        "F_R": traction(terrain, mbc, pressure.right, vt[0], v_r, eps),
        "F_L": traction(terrain, mbc, pressure.left, vt[1], v_l, eps),
        "R_R": resistance(terrain, mbc, pressure.right, v_r, eps),
        "R_L": resistance(terrain, mbc, pressure.left, v_l, eps),
    }
    out["F_lat"], out["M_r"] = lateral(terrain, mbc, pressure, vy, om, eps)
    out["F_x"] = out["F_R"] + out["F_L"] - out["R_R"] - out["R_L"]
    out["M"] = half_tread * (out["F_R"] - out["F_L"] - out["R_R"] + out["R_L"]) + out["M_r"]
    return out


def end_zone_mu(dolly, e: float) -> float:
    """Dolly friction coefficient over its travel (sec. 4.4, the project's documented form)."""
    k = math.log(100.0) / dolly.end_zone_width
    excess = dolly.end_zone_friction - dolly.friction
    return dolly.friction + excess * (math.exp(-k * (e - dolly.travel_min))
                                      + math.exp(-k * (dolly.travel_max - e)))


# ------------------------------------------------------------------- maximal coordinates
@dataclass
class Body:
    """A planar rigid body: coordinates ``q[3 i : 3 i + 3]`` of its centre of mass."""

    index: int
    mass: float
    inertia: float
    pos: np.ndarray = field(default_factory=lambda: np.zeros(2))
    theta: float = 0.0
    vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    omega: float = 0.0


@dataclass
class Point:
    """A point fixed on a body (or fixed in the ground when ``body`` is None).

    ``jac`` (2 x n) maps ``qdd`` to its acceleration, ``bias`` is the rest (``-omega^2 R rho``).
    """

    pos: np.ndarray
    vel: np.ndarray
    jac: np.ndarray
    bias: np.ndarray


def body_point(body: Body | None, rho, n: int, fixed=None) -> Point:
    """A point at body-frame offset ``rho`` from the centre of mass of ``body``."""
    jac = np.zeros((2, n))
    if body is None:
        return Point(np.asarray(fixed, float), np.zeros(2), jac, np.zeros(2))
    arm = rot(body.theta) @ np.asarray(rho, float)
    jac[:, 3 * body.index : 3 * body.index + 2] = np.eye(2)
    jac[:, 3 * body.index + 2] = perp(arm)
    return Point(body.pos + arm, body.vel + body.omega * perp(arm), jac,
                 -body.omega**2 * arm)


@dataclass
class Link:
    """Pig ``i`` behind MBC ``i`` and its dolly on MBC ``i+1`` (or on the fixed rail)."""

    pig: Body
    dolly: Body
    rows: dict  # constraint name -> row indices
    e_d: float = 0.0
    v_d: float = 0.0
    theta_p: float = 0.0


@dataclass(frozen=True)
class Solution:
    """One consistent solution of the chain at a state.

    Attributes
    ----------
    nudot : numpy.ndarray, shape (N, 3)
        ``[dv_x/dt, dv_y/dt, domega/dt]`` of every MBC's geometric centre, body frame.
    forces : dict of str to float
        Per link ``i`` (dolly ``k = i + 1``): ``F_PM_x_i, F_PM_y_i, F_DP_x_i, F_DP_y_i``
        (global [N]), ``N_k``, ``T_k``, ``f_D_k`` (friction on MBC k along its axis),
        ``e_D_k``, ``v_D_k``, ``theta_P_i``; per MBC ``j`` the track forces ``F_R_j``, ...
    signs : tuple of float
        Sign pattern of the normal forces used for ``|N|`` (exact model).
    """

    nudot: np.ndarray
    forces: dict
    signs: tuple


class ReferenceChain:
    """The chain of a ``ModelParams`` in maximal coordinates (see the module docstring).

    Parameters
    ----------
    params : chs_ocp.config.params.ModelParams
        Only its values are read.
    smoothing : Smoothing
        Zero scales: the seed's exact equations.
    tail_rail : tuple of float
        Pose ``(X, Y, heading)`` of the fixed rail of a ``tail = true`` train.
    """

    def __init__(self, params, smoothing: Smoothing = Smoothing(), tail_rail=(0.0, 0.0, 0.0)):
        self.p = params
        self.eps = smoothing
        self.n = params.n_mbc
        self.n_links = params.n_mbc - 1 + int(params.tail)
        self.rail = tail_rail
        self.n_bodies = self.n + 2 * self.n_links
        self.nq = 3 * self.n_bodies
        self.nc = 6 * self.n_links

    # ------------------------------------------------------------------ configuration
    def _mbcs(self, x) -> list[Body]:
        """MBC bodies from the package's state (geometric centre, body-frame velocity)."""
        bodies = []
        for j, m in enumerate(self.p.mbcs):
            X, Y, th, vx, vy, om = x[6 * j : 6 * j + 6]
            arm = rot(th) @ np.array([m.cg_offset_x, m.cg_offset_y])
            centre_vel = rot(th) @ np.array([vx, vy])
            bodies.append(Body(j, m.mass, m.yaw_inertia, np.array([X, Y]) + arm, th,
                               centre_vel + om * perp(arm), om))
        return bodies

    def _geometric_centre(self, mbcs: list[Body], j: int | None) -> Point:
        """The geometric centre of MBC ``j`` (None: the rail's origin)."""
        if j is None:
            return body_point(None, None, self.nq, fixed=self.rail[:2])
        m = self.p.mbcs[j]
        return body_point(mbcs[j], [-m.cg_offset_x, -m.cg_offset_y], self.nq)

    def _rear_pin(self, mbcs: list[Body], j: int) -> Point:
        m = self.p.mbcs[j]
        return body_point(mbcs[j], [-m.rear_pin_offset - m.cg_offset_x, -m.cg_offset_y],
                          self.nq)

    def configure(self, x) -> tuple[list[Body], list[Link]]:
        """All bodies, positions and velocities, from the 6N MBC state.

        The dolly position solves ``|pin - (centre + e u)| = L`` for the root behind the pin
        (the pig trails); the pig and dolly velocities solve the velocity constraints
        ``J qd = 0`` for the dependent bodies.
        """
        mbcs = self._mbcs(np.asarray(x, float))
        length = self.p.pig.length
        links = []
        for i in range(self.n_links):
            behind = i + 1 if i + 1 < self.n else None
            pin = self._rear_pin(mbcs, i).pos
            centre = self._geometric_centre(mbcs, behind).pos
            heading = mbcs[behind].theta if behind is not None else self.rail[2]
            axis = np.array([math.cos(heading), math.sin(heading)])
            rel = pin - centre
            # |rel - e axis|^2 = L^2: e^2 - 2 (rel.axis) e + |rel|^2 - L^2 = 0
            roots = np.roots([1.0, -2.0 * rel @ axis, rel @ rel - length**2])
            if np.iscomplexobj(roots) and np.any(np.abs(roots.imag) > 0):
                raise ValueError(f"pig {i + 1} cannot reach")
            e_d = float(np.min(roots.real))
            dolly_pos = centre + e_d * axis
            along = pin - dolly_pos
            theta_p = heading + math.atan2(cross(axis, along), axis @ along)
            idx = self.n + 2 * i
            pig = Body(idx, self.p.pig.mass, self.p.pig.yaw_inertia,
                       0.5 * (pin + dolly_pos), theta_p)
            dolly = Body(idx + 1, self.p.dolly.mass, self.p.dolly.yaw_inertia, dolly_pos,
                         heading)
            rows = {name: 6 * i + np.arange(a, b) for name, a, b in (
                ("pin", 0, 2), ("rest", 2, 4), ("rail", 4, 5), ("heading", 5, 6))}
            links.append(Link(pig, dolly, rows, e_d=e_d, theta_p=theta_p))
        self._solve_dependent_velocities(mbcs, links)
        return mbcs, links

    def _solve_dependent_velocities(self, mbcs, links) -> None:
        qd = np.zeros(self.nq)
        for b in mbcs:
            qd[3 * b.index : 3 * b.index + 3] = [*b.vel, b.omega]
        jac, _ = self.constraints(mbcs, links)
        dep = np.arange(3 * self.n, self.nq)
        free = np.arange(3 * self.n)
        qd[dep] = np.linalg.solve(jac[:, dep], -jac[:, free] @ qd[free])
        for link in links:
            for b in (link.pig, link.dolly):
                b.vel = qd[3 * b.index : 3 * b.index + 2].copy()
                b.omega = float(qd[3 * b.index + 2])
        for i, link in enumerate(links):
            behind = i + 1 if i + 1 < self.n else None
            heading = mbcs[behind].theta if behind is not None else self.rail[2]
            axis = np.array([math.cos(heading), math.sin(heading)])
            contact = self._contact(mbcs, behind, link.dolly.pos)
            link.v_d = float((link.dolly.vel - contact) @ axis)

    def _contact(self, mbcs, j: int | None, where) -> np.ndarray:
        """Velocity of the material point of MBC ``j`` (or the rail) under ``where``."""
        if j is None:
            return np.zeros(2)
        b = mbcs[j]
        return b.vel + b.omega * perp(where - b.pos)

    # --------------------------------------------------------------------- constraints
    def constraints(self, mbcs, links) -> tuple[np.ndarray, np.ndarray]:
        """Constraint Jacobian ``J`` (6 per link) and ``gamma`` with ``J qdd = gamma``."""
        jac = np.zeros((self.nc, self.nq))
        gamma = np.zeros(self.nc)
        half = 0.5 * self.p.pig.length
        for i, link in enumerate(links):
            behind = i + 1 if i + 1 < self.n else None
            r = link.rows
            # pig front at the rear pin of MBC i; pig rear at the dolly (revolute pins)
            front = body_point(link.pig, [half, 0.0], self.nq)
            rear = body_point(link.pig, [-half, 0.0], self.nq)
            dolly = body_point(link.dolly, [0.0, 0.0], self.nq)
            pin = self._rear_pin(mbcs, i)
            jac[r["pin"]] = pin.jac - front.jac  # force +lambda on MBC i = F_PM
            gamma[r["pin"]] = -(pin.bias - front.bias)
            jac[r["rest"]] = rear.jac - dolly.jac  # force +lambda on the pig = F_DP
            gamma[r["rest"]] = -(rear.bias - dolly.bias)
            # dolly on the axis through the geometric centre: c = -(p_D - p_O) . n = 0,
            # so that the force on the dolly is -lambda n (lambda = N of 4.36-4.41)
            centre = self._geometric_centre(mbcs, behind)
            if behind is None:
                heading, om, col = self.rail[2], 0.0, None
            else:
                heading, om, col = mbcs[behind].theta, mbcs[behind].omega, 3 * behind + 2
            u = np.array([math.cos(heading), math.sin(heading)])
            nrm = perp(u)
            rel, rel_v = dolly.pos - centre.pos, dolly.vel - centre.vel
            row = -nrm @ (dolly.jac - centre.jac)
            if col is not None:
                row[col] += rel @ u  # d n / d theta = -u
            jac[r["rail"][0]] = row
            # c'' = -[(a_D - a_O).n - 2 om (v_D - v_O).u - alpha (p_D - p_O).u
            #         - om^2 (p_D - p_O).n]
            gamma[r["rail"][0]] = (nrm @ (dolly.bias - centre.bias) - 2 * om * rel_v @ u
                                   - om**2 * rel @ nrm)
            # the dolly keeps its MBC's (or the rail's) heading: torque T on the dolly
            jac[r["heading"][0], 3 * link.dolly.index + 2] = 1.0
            if col is not None:
                jac[r["heading"][0], col] = -1.0
        return jac, gamma

    # -------------------------------------------------------------------------- forces
    def pressures(self, links) -> list[LinePressure]:
        """Track pressures of every MBC with the pig and dolly loads (4.2-4.11)."""
        half_pig = 0.5 * self.p.pig.mass * G
        out = []
        for j, m in enumerate(self.p.mbcs):
            loads = []
            if j < self.n_links:  # half of pig j+1 rests on the rear pin
                loads.append((-half_pig, -m.rear_pin_offset))
            if j > 0:  # the dolly and half of pig j at e_D (the seed's front pin)
                loads.append((-(self.p.dolly.mass * G + half_pig), links[j - 1].e_d))
            out.append(seed_pressure(m, loads))
        return out

    def track_forces(self, x, u, links) -> list[dict]:
        """Ground forces of every MBC (body frame, at the geometric centre)."""
        pressures = self.pressures(links)
        return [ground_forces(self.p.terrain, m, pressures[j], x[6 * j + 3 : 6 * j + 6],
                              u[2 * j : 2 * j + 2], self.eps.velocity)
                for j, m in enumerate(self.p.mbcs)]

    def _assemble(self, mbcs, links, ground):
        """Mass matrix, applied forces without friction, and per-dolly friction directions.

        Returns ``(M, Q, friction)`` where each dolly contributes the generalized force
        ``direction * f`` with ``f = sign(v_D) mu (|N| + W_v)`` along its MBC's axis.
        """
        M = np.zeros((self.nq, self.nq))
        Q = np.zeros(self.nq)
        for b in mbcs + [b for lk in links for b in (lk.pig, lk.dolly)]:
            k = 3 * b.index
            M[k : k + 3, k : k + 3] = np.diag([b.mass, b.mass, b.inertia])
        for j, b in enumerate(mbcs):
            m = self.p.mbcs[j]
            f_global = rot(b.theta) @ np.array([ground[j]["F_x"], ground[j]["F_lat"]])
            arm = -rot(b.theta) @ np.array([m.cg_offset_x, m.cg_offset_y])  # G -> centre
            Q[3 * j : 3 * j + 2] += f_global
            Q[3 * j + 2] += ground[j]["M"] + cross(arm, f_global)
        friction = []
        weight = (self.p.dolly.mass + 0.5 * self.p.pig.mass) * G
        for i, link in enumerate(links):
            behind = i + 1 if i + 1 < self.n else None
            heading = mbcs[behind].theta if behind is not None else self.rail[2]
            u = np.array([math.cos(heading), math.sin(heading)])
            direction = np.zeros(self.nq)
            d = 3 * link.dolly.index
            direction[d : d + 2] = -u  # on the dolly
            if behind is not None:  # reaction on the MBC, at the dolly
                b = mbcs[behind]
                direction[3 * behind : 3 * behind + 2] += u
                direction[3 * behind + 2] += cross(link.dolly.pos - b.pos, u)
            coefficient = sgn(link.v_d, self.eps.dolly_velocity) * end_zone_mu(
                self.p.dolly, link.e_d)
            friction.append((direction, coefficient, weight))
        return M, Q, friction

    def _solve_linear(self, M, Q, jac, gamma, friction, abs_normal):
        """Solve with ``|N_k|`` given as ``s_k N_k + r_k`` (s, r per dolly)."""
        n, nc = self.nq, self.nc
        A = np.zeros((n + nc, n + nc))
        rhs = np.zeros(n + nc)
        A[:n, :n] = M
        A[:n, n:] = -jac.T
        A[n:, :n] = jac
        rhs[:n] = Q
        rhs[n:] = gamma
        for i, ((direction, coef, weight), (s, r)) in enumerate(
                zip(friction, abs_normal, strict=True)):
            col = n + 6 * i + 4  # the rail multiplier: N
            A[:n, col] -= direction * coef * s
            rhs[:n] += direction * coef * (r + weight)
        z = np.linalg.solve(A, rhs)
        return z[:n], z[n:]

    def _solution(self, x, mbcs, links, ground, qdd, lam, signs, friction) -> Solution:
        nudot = np.zeros((self.n, 3))
        for j, b in enumerate(mbcs):
            centre = self._geometric_centre(mbcs, j)
            acc = centre.jac @ qdd + centre.bias
            vx, vy, om = x[6 * j + 3 : 6 * j + 6]
            a_body = rot(b.theta).T @ acc
            nudot[j] = [a_body[0] + om * vy, a_body[1] - om * vx, qdd[3 * j + 2]]
        out = {}
        for j, g in enumerate(ground):
            out.update({f"{k}_{j + 1}": g[k] for k in ("F_R", "F_L", "R_R", "R_L", "F_lat",
                                                        "M_r")})
        for i, link in enumerate(links):
            k, lm = i + 2, lam[6 * i : 6 * i + 6]
            normal = lm[4]
            a_n = abs(normal) if self.eps.force == 0.0 else normal * sgn(normal,
                                                                         self.eps.force)
            _, coef, weight = friction[i]
            out.update({f"F_PM_x_{i + 1}": lm[0], f"F_PM_y_{i + 1}": lm[1],
                        f"F_DP_x_{i + 1}": lm[2], f"F_DP_y_{i + 1}": lm[3],
                        f"N_{k}": normal, f"T_{k}": lm[5], f"f_D_{k}": coef * (a_n + weight),
                        f"e_D_{k}": link.e_d, f"v_D_{k}": link.v_d,
                        f"theta_P_{i + 1}": link.theta_p})
        return Solution(nudot, out, tuple(signs))

    def solve(self, x, u) -> list[Solution]:
        """Every consistent solution at state ``x`` (6N) and track speeds ``u`` (2N).

        Exact scales: every sign pattern of the normal forces is tried (2^(links) solves) and
        each pattern with ``sign(N_k) = s_k`` for all k is returned. Smoothed: the one solution
        of ``|N| = N sign(N, eps_f)``, found by a root finder.
        """
        x, u = np.asarray(x, float), np.asarray(u, float)
        mbcs, links = self.configure(x)
        ground = self.track_forces(x, u, links)
        M, Q, friction = self._assemble(mbcs, links, ground)
        jac, gamma = self.constraints(mbcs, links)
        normal_rows = [6 * i + 4 for i in range(self.n_links)]
        if self.eps.force == 0.0:
            found = []
            for signs in itertools.product((1.0, -1.0), repeat=self.n_links):
                qdd, lam = self._solve_linear(M, Q, jac, gamma, friction,
                                              [(s, 0.0) for s in signs])
                scale = 1e-9 * (1.0 + np.max(np.abs(lam), initial=0.0))
                if all(s * lam[r] >= -scale for s, r in zip(signs, normal_rows, strict=True)):
                    found.append(self._solution(x, mbcs, links, ground, qdd, lam, signs,
                                                friction))
            return found
        eps_f = self.eps.force

        def residual(normal):
            fixed = [(0.0, nk * sgn(nk, eps_f)) for nk in normal]
            _, lam = self._solve_linear(M, Q, jac, gamma, friction, fixed)
            return lam[normal_rows] - normal

        start = np.zeros(self.n_links)
        normal = fsolve(residual, start, xtol=1e-12)
        fixed = [(0.0, nk * sgn(nk, eps_f)) for nk in normal]
        qdd, lam = self._solve_linear(M, Q, jac, gamma, friction, fixed)
        return [self._solution(x, mbcs, links, ground, qdd, lam, (), friction)]

    # ------------------------------------------------------------------ invariants
    def velocities(self, x) -> list[Body]:
        """Every body with its position and velocity (for energy and momenta)."""
        mbcs, links = self.configure(np.asarray(x, float))
        return mbcs + [b for lk in links for b in (lk.pig, lk.dolly)]

    def accelerations(self, x, u) -> np.ndarray:
        """``qdd`` of every body with ``|N| = N`` taken for every dolly: the solution of a
        frictionless chain (where the pattern does not matter), for the momentum balances."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        mbcs, links = self.configure(x)
        ground = self.track_forces(x, u, links)
        M, Q, friction = self._assemble(mbcs, links, ground)
        jac, gamma = self.constraints(mbcs, links)
        qdd, _ = self._solve_linear(M, Q, jac, gamma, friction, [(1.0, 0.0)] * self.n_links)
        return qdd
