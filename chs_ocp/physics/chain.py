"""Dynamics of the MBC-Pig-Dolly chain for any number of MBCs (eqs. 4.30-4.51, sec. 4.4).

Sketch (N = 3, travel to the right; ``tail = true`` adds pig 3 and dolly 4 on a fixed rail)::

     (tail rail)      Pig 3      MBC 3        Pig 2        MBC 2        Pig 1        MBC 1
   ====D====-=-=-=-=-=-=-=-=-[ D    o ]-=-=-=-=-=-=-=-[ D    o ]-=-=-=-=-=-=-=-[      o ]  -->
       `- dolly 4               |    `- rear pin of MBC 3                           `- pin
                                `- dolly 3 (slides on MBC 3)

The state holds only the 6N MBC values; pig angles and dolly positions follow from the poses
(:mod:`chs_ocp.physics.kinematics`). The free-body equations of the seed are written for every body:

- MBC ``j`` (4.30-4.32, 4.39-4.41), in its body frame at the geometric centre
  (:mod:`chs_ocp.physics.mbc`): ground forces, the pin force ``F_PM`` of pig ``j`` at the rear pin,
  and from dolly ``j`` the normal force ``N``, the friction ``f`` along the MBC and the torque
  ``-T``;
- pig ``i`` (4.33-4.35): ``m_P a_P = -F_PM + F_DP``, moments of both about its centre;
- dolly ``i+1`` (4.36-4.38): ``m_D a_D = -N n - f u - F_DP``, ``I_D alpha = T``;

with ``f = sign(v_D) mu(e_D) (|N| + (m_D + m_P/2) g)``. The pig and dolly accelerations are
``J qdd + Jdot qd`` of the closed-form loop closure, computed by CasADi (this replaces the
hand-derived and partly misprinted coefficients of 4.42-4.50). The unknowns
``[nudot_1, lambda_1, nudot_2, lambda_2, ..., nudot_N]`` (``lambda_i = [F_PM_x, F_PM_y, F_DP_x,
F_DP_y, N, T]``, global components) form a block-banded linear system that CasADi's sparse QR
solves with cost linear in N (no dense inverse).

With a tail, the last pig rests on a dolly sliding on the fixed belt-tailpiece rail, treated
as a dolly on an MBC that stands still at ``ChainOptions.tail_rail`` (five more unknowns,
no rotation equation: the rail holds the dolly's heading).

The sign problem (end of sec. 4.3): friction depends on ``|N|``. The smoothed model replaces
``|N|`` by the smooth abs with the force scale and solves the resulting equations by a fixed
number of Newton steps (each a linearization ``|N| ~ s N + r``, starting from ``s = r = 0``),
unrolled in the expression graph. The exact oracle (:func:`exact_accelerations`) enumerates
the 2^(N-1) sign patterns as the seed does.

End-zone friction (sec. 4.4, Fig. 4.8 missing): ``mu(e) = mu + (mu_end - mu) (exp(-k (e -
e_min)/w) + exp(-k (e_max - e)/w))`` with ``k = ln 100``: the coefficient reaches
``mu_end`` at a travel limit and its excess falls to 1% one zone width ``w`` inside. Beyond a
limit (where a simulation stops anyway) it keeps growing up to 100 times ``mu_end`` one zone
width outside, and is constant further out, so that an optimizer's trial points stay finite.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from chs_ocp.config.params import GRAVITY, DollyParams, ModelParams
from chs_ocp.physics import mbc, smooth
from chs_ocp.physics.kinematics import link_kinematics
from chs_ocp.physics.terrain import TRACK_FORCE_OUTPUTS, TractionMethod, pressure, track_forces

#: Decay rate of the end-zone friction: excess falls to 1% one zone width from the limit.
END_ZONE_DECAY = math.log(100.0)
LINK_FORCE_NAMES = ("F_PM_x", "F_PM_y", "F_DP_x", "F_DP_y", "N", "T")
"""Constraint forces of a link, in the order of the unknown vector."""


@dataclass(frozen=True)
class ChainOptions:
    """How the chain equations are built.

    Attributes
    ----------
    exact : bool
        True: exact sign/abs everywhere (the oracle's equations); False: smoothed with the
        scales of the model file.
    traction : {"closed_form", "gauss"}
        Evaluation of the shear integral (see :func:`chs_ocp.physics.terrain.tractive_effort`).
    gauss_nodes : int
        Quadrature nodes for ``traction="gauss"``.
    dolly_iterations : int
        Linear solves of the smoothed ``|N|`` problem (1 = no Newton correction).
    tail_rail : tuple of float
        Pose ``(X, Y, heading)`` [m, m, rad] of the fixed belt-tailpiece rail of a
        ``tail = true`` model: the tail dolly rides on it like a dolly on an MBC standing at
        that pose (``e_D`` measured along the rail from this point, same travel limits).
    """

    exact: bool = False
    traction: TractionMethod = "closed_form"
    gauss_nodes: int = 16
    dolly_iterations: int = 3
    tail_rail: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.traction not in ("closed_form", "gauss"):
            raise ValueError(f"traction must be 'closed_form' or 'gauss', got {self.traction!r}")
        if self.gauss_nodes < 2:
            raise ValueError(f"gauss_nodes must be >= 2, got {self.gauss_nodes}")
        if self.dolly_iterations < 1:
            raise ValueError(f"dolly_iterations must be >= 1, got {self.dolly_iterations}")


@dataclass(frozen=True)
class ChainFunctions:
    """The built functions of a chain (see :func:`build_chain`).

    Attributes
    ----------
    dynamics : casadi.Function
        ``xdot = dynamics(x, u)``.
    outputs : casadi.Function
        ``outputs(x, u)`` with the named outputs of :func:`output_names`.
    system : casadi.Function
        ``(A, b) = system(x, u, s, r)``: the linear system in the unknowns for the
        linearization ``|N_k| = s_k N_k + r_k``; the exact oracle uses it with ``r = 0``.
    reach : casadi.Function
        ``reach(x)``: ``|b|/L`` of every link (>= 1: out of reach) and ``e_D`` of every dolly.
    """

    dynamics: ca.Function
    outputs: ca.Function
    system: ca.Function
    reach: ca.Function


def state_names(n_mbc: int) -> tuple[str, ...]:
    """State names ``X_1, Y_1, theta_1, vx_1, vy_1, omega_1, X_2, ...``."""
    return tuple(f"{s}_{i}" for i in range(1, n_mbc + 1) for s in mbc.STATE_NAMES)


def input_names(n_mbc: int) -> tuple[str, ...]:
    """Input names ``VtR_1, VtL_1, VtR_2, ...``."""
    return tuple(f"{s}_{i}" for i in range(1, n_mbc + 1) for s in mbc.INPUT_NAMES)


#: Outputs of a link and whether they are indexed by the dolly (k = i + 1) or the pig (i).
_LINK_OUTPUTS = (("theta_P", False), ("e_D", True), ("v_D", True), ("N", True), ("T", True),
                 ("mu_D", True), ("f_D", True), ("F_PM_x", False), ("F_PM_y", False),
                 ("F_DP_x", False), ("F_DP_y", False))


def output_names(n_mbc: int, tail: bool = False) -> tuple[str, ...]:
    """Named outputs of the chain, 1-based: per MBC, per pig ``i`` and dolly ``k = i + 1``.

    Per MBC ``i``: ``F_R_i, F_L_i, R_R_i, R_L_i, F_lat_i, M_r_i, slip_R_i, slip_L_i, d_i,
    R_t_i`` (see :func:`chs_ocp.physics.terrain.track_forces`) and the track ground speeds
    ``V_R_i, V_L_i``. Per pig ``i`` (joining MBC ``i`` and ``i+1``): ``theta_P_i``,
    ``F_PM_x_i, F_PM_y_i`` (force of pig on MBC ``i`` at the pin, global frame [N]),
    ``F_DP_x_i, F_DP_y_i`` (force of dolly on pig [N]). Per dolly ``k`` on MBC ``k``:
    ``e_D_k`` [m], ``v_D_k`` [m/s], ``N_k`` (normal force of MBC on dolly along ``-n_k`` [N]),
    ``T_k`` [N m], ``mu_D_k`` (end-zone friction coefficient), ``f_D_k`` (friction force
    on MBC ``k`` along its axis [N]). With ``tail``, pig ``N`` and the tail dolly ``N+1`` on
    the fixed rail have the same outputs except ``T`` (the rail holds the dolly's heading).
    Last, ``dolly_residual`` [N]: the change of ``N`` in the last Newton step of the ``|N|``
    problem (0 when converged).
    """
    names = [f"{s}_{i}" for i in range(1, n_mbc + 1) for s in TRACK_FORCE_OUTPUTS]
    for i in range(1, n_mbc + int(tail)):
        names += [f"{s}_{i + 1 if by_dolly else i}" for s, by_dolly in _link_outputs(i == n_mbc)]
    names.append("dolly_residual")
    return tuple(names)


def _link_outputs(tail: bool) -> tuple[tuple[str, bool], ...]:
    """Outputs of one link (the tail dolly has no torque ``T``: the rail holds its heading)."""
    return tuple(item for item in _LINK_OUTPUTS if not (tail and item[0] == "T"))


def pin_loads(params: ModelParams, j: int, e_d=None) -> list:
    """Vertical pin loads ``(F_z, x)`` on MBC ``j`` (0-based), for :func:`terrain.pressure`.

    Half a pig at the rear pin (if pig ``j+1`` exists, the tail pig included), and the dolly
    plus half a pig at the dolly position ``e_d`` (MBC 2..N; ``e_d`` float or SX; None leaves
    the dolly load out) [N, m].
    """
    m = params.mbcs[j]
    half_pig = 0.5 * params.pig.mass * GRAVITY
    loads = []
    if j < params.n_mbc - 1 + int(params.tail):
        loads.append((-half_pig, -m.rear_pin_offset))
    if j > 0 and e_d is not None:
        loads.append((-(params.dolly.mass * GRAVITY + half_pig), e_d))
    return loads


def end_zone_friction(dolly: DollyParams, e_d):
    """Dolly friction coefficient over the travel range (sec. 4.4), smooth in ``e_D``.

    Parameters
    ----------
    dolly : DollyParams
        ``friction`` (mu away from the limits), ``end_zone_friction`` (value at a limit),
        ``end_zone_width`` [m], ``travel_min``, ``travel_max`` [m].
    e_d : casadi.SX or float
        Dolly position on its MBC [m].

    Returns
    -------
    casadi.SX or float
        ``mu + (mu_end - mu) (exp(-k (e - e_min)/w) + exp(-k (e_max - e)/w))``, ``k = ln 100``.
    """
    w = dolly.end_zone_width
    k = END_ZONE_DECAY / w
    excess = dolly.end_zone_friction - dolly.friction
    inside_min = ca.fmax(e_d - dolly.travel_min, -w)
    inside_max = ca.fmax(dolly.travel_max - e_d, -w)
    return dolly.friction + excess * (ca.exp(-k * inside_min) + ca.exp(-k * inside_max))


def _solve(a, b):
    """Solve the sparse system with CasADi's sparse QR (fill stays inside the band)."""
    v, r, beta, prinv, pc = ca.qr_sparse(a)
    return ca.qr_solve(b, v, r, beta, prinv, pc)


def _global_rates(theta, nu):
    """Global rates ``qd = T nu`` and the rest ``c`` of ``qdd = T nudot + c``."""
    c, s = ca.cos(theta), ca.sin(theta)
    rot = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    qd = ca.mtimes(rot, nu)
    om = nu[2]
    extra = ca.vertcat(om * (-c * nu[1] - s * nu[0]), om * (-s * nu[1] + c * nu[0]), 0)
    return rot, qd, extra


class _Chain:
    """Symbolic pieces of one chain, shared by the functions of :func:`build_chain`."""

    def __init__(self, params: ModelParams, options: ChainOptions) -> None:
        self.params = params
        self.n = n = params.n_mbc
        self.n_links = n - 1 + int(params.tail)
        self.size = 9 * n - 6 + (5 if params.tail else 0)
        self.eps_v = 0.0 if options.exact else params.smoothing.velocity
        self.eps_f = 0.0 if options.exact else params.smoothing.force
        self.eps_d = 0.0 if options.exact else params.smoothing.dolly_velocity
        self.x = ca.SX.sym("x", 6 * n)
        self.u = ca.SX.sym("u", 2 * n)
        self.s = ca.SX.sym("s", self.n_links)
        self.r = ca.SX.sym("r", self.n_links)
        self.poses = [self.x[6 * j : 6 * j + 3] for j in range(n)]
        self.nus = [self.x[6 * j + 3 : 6 * j + 6] for j in range(n)]
        self.rates = [_global_rates(q[2], nu) for q, nu in zip(self.poses, self.nus, strict=True)]
        self.rail = ca.DM(options.tail_rail)
        self.links = [self._link(j) for j in range(self.n_links)]
        self.ground = [self._ground(j, options) for j in range(n)]

    def _link(self, j: int) -> dict:
        """Kinematics of link ``j`` (pig j+1 behind MBC j, 0-based; j = N-1 is the tail)."""
        p = self.params
        fn = link_kinematics(p.mbcs[j].rear_pin_offset, p.pig.length)
        tail = j == self.n - 1
        pose_b = self.rail if tail else self.poses[j + 1]
        rate_b = ca.DM.zeros(3) if tail else self.rates[j + 1][1]
        s, sd, jac, bias, reach = fn(ca.vertcat(self.poses[j], pose_b),
                                     ca.vertcat(self.rates[j][1], rate_b))
        rot_a, _, extra_a = self.rates[j]
        ka = ca.mtimes(jac[:, 0:3], rot_a)
        k0 = ca.mtimes(jac[:, 0:3], extra_a) + bias
        kb = None
        if not tail:
            rot_b, _, extra_b = self.rates[j + 1]
            kb = ca.mtimes(jac[:, 3:6], rot_b)
            k0 = k0 + ca.mtimes(jac[:, 3:6], extra_b)
        e_d, v_d = s[0], sd[0]
        return {
            "tail": tail, "theta_b": pose_b[2],
            "s": s, "sd": sd, "ka": ka, "kb": kb, "k0": k0, "reach": reach,
            "e_D": e_d, "v_D": v_d,
            "mu": end_zone_friction(p.dolly, e_d),
            "sign_v": smooth.sign(v_d, self.eps_d),
            "weight": (p.dolly.mass + 0.5 * p.pig.mass) * GRAVITY,
        }

    def _ground(self, j: int, options: ChainOptions) -> dict:
        """Track forces of MBC ``j`` with its vertical pin and dolly loads."""
        p = self.params
        m = p.mbcs[j]
        e_d = self.links[j - 1]["e_D"] if j > 0 else None
        sigma = pressure(m, m.mass * GRAVITY, pin_loads(p, j, e_d)).as_list()
        fn = track_forces(p.terrain, m, self.eps_v, options.traction, options.gauss_nodes)
        values = fn(self.nus[j], self.u[2 * j : 2 * j + 2], ca.vertcat(*sigma))
        return dict(zip(TRACK_FORCE_OUTPUTS, values, strict=True))

    def system(self, s, r):
        """Assemble ``A w = b`` for the linearization ``|N_k| = s_k N_k + r_k``."""
        p, n = self.params, self.n
        a = ca.SX(self.size, self.size)
        b = ca.SX(self.size, 1)
        for j in range(n):
            row = 9 * j
            m = p.mbcs[j]
            a[row : row + 3, row : row + 3] = mbc.mass_matrix(m)
            wrench = mbc.ground_wrench(m, self.ground[j])
            inertial = mbc.inertial_forces(m, self.nus[j])
            b[row : row + 3] = ca.vertcat(*[w + i for w, i in zip(wrench, inertial, strict=True)])
            theta = self.poses[j][2]
            c, sn = ca.cos(theta), ca.sin(theta)
            if j < self.n_links:  # pin force of pig j+1 at the rear pin, global -> body frame
                er = m.rear_pin_offset
                a[row : row + 3, row + 3 : row + 5] = -ca.vertcat(
                    ca.horzcat(c, sn), ca.horzcat(-sn, c), ca.horzcat(er * sn, -er * c)
                )
            if j > 0:  # dolly j rides on MBC j: normal force, friction, torque
                link = self.links[j - 1]
                col = 9 * (j - 1) + 3
                fric = link["sign_v"] * link["mu"]
                a[row : row + 3, col + 4] = -ca.vertcat(fric * s[j - 1], 1.0, link["e_D"])
                a[row + 2, col + 5] = 1.0
                b[row] += fric * (r[j - 1] + link["weight"])
        for j, link in enumerate(self.links):
            self._link_rows(a, b, j, link, s[j], r[j])
        return a, b

    def _link_rows(self, a, b, j, link, s_j, r_j) -> None:
        """Pig and dolly equations of link ``j`` (rows and forces at ``9 j + 3``)."""
        p = self.params
        row = col = 9 * j + 3
        va, vb = 9 * j, 9 * (j + 1)
        ka, kb, k0 = link["ka"], link["kb"], link["k0"]
        m_p, i_p, half = p.pig.mass, p.pig.yaw_inertia, 0.5 * p.pig.length
        m_d, i_d = p.dolly.mass, p.dolly.yaw_inertia
        theta_p = link["s"][1]
        lever = half * ca.horzcat(-ca.sin(theta_p), ca.cos(theta_p))
        theta_b = link["theta_b"]
        ub = ca.vertcat(ca.cos(theta_b), ca.sin(theta_b))
        nb = ca.vertcat(-ca.sin(theta_b), ca.cos(theta_b))
        fric = link["sign_v"] * link["mu"]
        eye = ca.DM.eye(2)
        # accelerations of the dependent coordinates: sdd = ka nudot_a + kb nudot_b + k0
        coupling = [(va, ka)] if link["tail"] else [(va, ka), (vb, kb)]
        for cols, k in coupling:
            a[row : row + 2, cols : cols + 3] = m_p * k[2:4, :]  # pig centre
            a[row + 2, cols : cols + 3] = i_p * k[1, :]  # pig heading
            a[row + 3 : row + 5, cols : cols + 3] = m_d * k[4:6, :]  # dolly
        # pig translation (4.33-4.34): m_P a_P + F_PM - F_DP = 0
        a[row : row + 2, col : col + 2] = eye
        a[row : row + 2, col + 2 : col + 4] = -eye
        b[row : row + 2] = -m_p * k0[2:4]
        # pig rotation (4.35)
        a[row + 2, col : col + 2] = lever
        a[row + 2, col + 2 : col + 4] = lever
        b[row + 2] = -i_p * k0[1]
        # dolly translation (4.36-4.37): m_D a_D + N n + f u + F_DP = 0
        a[row + 3 : row + 5, col + 2 : col + 4] = eye
        a[row + 3 : row + 5, col + 4] = nb + fric * s_j * ub
        b[row + 3 : row + 5] = -m_d * k0[4:6] - fric * (r_j + link["weight"]) * ub
        if not link["tail"]:  # dolly rotation (4.38): I_D alpha_{j+1} = T
            a[row + 5, vb + 2] = i_d
            a[row + 5, col + 5] = -1.0

    def solve(self, iterations: int):
        """Unknown vector of the smoothed model after ``iterations`` Newton solves."""
        s = ca.DM.zeros(self.n_links)
        r = ca.DM.zeros(self.n_links)
        w = w_prev = None
        for _ in range(iterations if self.n_links else 1):
            w_prev = w
            w = _solve(*self.system(s, r))
            normal_forces = self.normal_forces(w)
            s = smooth.abs_slope(normal_forces, self.eps_f)
            r = smooth.abs_(normal_forces, self.eps_f) - s * normal_forces
        if w_prev is None:
            residual = ca.SX(0)
        else:
            residual = ca.mmax(ca.fabs(self.normal_forces(w) - self.normal_forces(w_prev)))
        return w, residual

    def normal_forces(self, w):
        """Dolly normal forces ``N`` picked from the unknown vector."""
        return ca.vertcat(*[w[9 * j + 3 + 4] for j in range(self.n_links)])

    def xdot(self, w):
        """State derivative from the unknown vector."""
        parts = []
        for j in range(self.n):
            parts += mbc.pose_rates(self.poses[j][2], self.nus[j])
            parts.append(w[9 * j : 9 * j + 3])
        return ca.vertcat(*parts)

    def output_values(self, w, residual) -> list:
        """Values of :func:`output_names`, in order."""
        values = [self.ground[j][name] for j in range(self.n) for name in TRACK_FORCE_OUTPUTS]
        for j, link in enumerate(self.links):
            forces = w[9 * j + 3 : min(9 * j + 9, self.size)]
            normal_force = forces[4]
            friction = link["sign_v"] * link["mu"] * (
                smooth.abs_(normal_force, self.eps_f) + link["weight"]
            )
            by_name = {
                "theta_P": link["s"][1], "e_D": link["e_D"], "v_D": link["v_D"],
                "N": normal_force, "mu_D": link["mu"], "f_D": friction,
                "F_PM_x": forces[0], "F_PM_y": forces[1],
                "F_DP_x": forces[2], "F_DP_y": forces[3],
                "T": None if link["tail"] else forces[5],
            }
            values += [by_name[name] for name, _ in _link_outputs(link["tail"])]
        values.append(residual)
        return values


def build_chain(params: ModelParams, options: ChainOptions | None = None) -> ChainFunctions:
    """Build the chain's named CasADi functions (SX, expanded).

    Parameters
    ----------
    params : ModelParams
        The model (``n_mbc >= 1``; ``n_mbc = 1`` is the one-MBC model of eqs. 4.24-4.29).
    options : ChainOptions, optional
        Exact or smoothed, traction integral, Newton steps of the ``|N|`` problem.

    Returns
    -------
    ChainFunctions
        ``dynamics``, ``outputs``, ``system`` and ``reach``.
    """
    options = options or ChainOptions()
    chain = _Chain(params, options)
    w, residual = chain.solve(options.dolly_iterations)
    x, u = chain.x, chain.u
    dynamics = ca.Function("dynamics", [x, u], [chain.xdot(w)], ["x", "u"], ["xdot"])
    names = output_names(params.n_mbc, params.tail)
    outputs = ca.Function(
        "outputs", [x, u], chain.output_values(w, residual), ["x", "u"], list(names)
    )
    a, b = chain.system(chain.s, chain.r)
    system = ca.Function("system", [x, u, chain.s, chain.r], [a, b],
                         ["x", "u", "s", "r"], ["A", "b"])
    reach = ca.Function(
        "reach",
        [x],
        [ca.vertcat(*[lk["reach"] for lk in chain.links]),
         ca.vertcat(*[lk["e_D"] for lk in chain.links])],
        ["x"],
        ["reach", "e_D"],
    )
    return ChainFunctions(dynamics=dynamics, outputs=outputs, system=system, reach=reach)


def exact_accelerations(system: ca.Function, x, u) -> tuple[np.ndarray, int]:
    """Exact chain accelerations by sign enumeration, as the seed does (end of sec. 4.3).

    Parameters
    ----------
    system : casadi.Function
        ``ChainFunctions.system`` of an exact build (``ChainOptions(exact=True)``).
    x : array_like, shape (6N,)
        State.
    u : array_like, shape (2N,)
        Track speeds.

    Returns
    -------
    w : numpy.ndarray, shape (9N - 6,) (+5 with a tail dolly)
        Unknowns ``[nudot_1, lambda_1, ..., nudot_N]`` of the first consistent sign pattern.
    solves : int
        Number of linear solves it took (at most 2^(number of dollies)).

    Raises
    ------
    RuntimeError
        If no sign pattern is consistent (``sign(N_k) = s_k`` for every dolly).
    """
    n_dollies = system.size1_in("s")
    zeros = np.zeros(n_dollies)
    for solves, signs in enumerate(itertools.product((1.0, -1.0), repeat=n_dollies), start=1):
        a, b = system(x, u, np.array(signs), zeros)
        w = np.linalg.solve(np.array(a), np.array(b).ravel())
        normal_forces = w[[9 * j + 7 for j in range(n_dollies)]]
        scale = 1e-9 * (1.0 + np.max(np.abs(w), initial=0.0))
        if np.all(np.array(signs) * normal_forces >= -scale):
            return w, solves
    raise RuntimeError(f"no consistent sign pattern of the dolly normal forces at x = {x}")
