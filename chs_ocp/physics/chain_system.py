"""The free-body equations of the chain as one sparse linear system, and its Newton solve.

The free-body equations of the seed are written for every body (eqs. 4.30-4.41):

- MBC ``j`` (4.30-4.32, 4.39-4.41), in its body frame at the geometric centre
  (:mod:`chs_ocp.physics.mbc`): ground forces, the pin force ``F_PM`` of pig ``j`` at the rear
  pin, and from dolly ``j`` the normal force ``N``, the friction ``f`` along the MBC and the
  torque ``-T``;
- pig ``i`` (4.33-4.35): ``m_P a_P = -F_PM + F_DP``, moments of both about its centre;
- dolly ``i+1`` (4.36-4.38): ``m_D a_D = -N n - f u - F_DP``, ``I_D alpha = T``;

with ``f = sign(v_D) mu(e_D) (|N| + (m_D + m_P/2) g)`` (:mod:`chs_ocp.physics.dolly`). The pig
and dolly accelerations are ``J qdd + Jdot qd`` of the closed-form loop closure
(:mod:`chs_ocp.physics.kinematics`), computed by CasADi (this replaces the hand-derived and
partly misprinted coefficients of 4.42-4.50). The unknowns ``[nudot_1, lambda_1, nudot_2,
lambda_2, ..., nudot_N]`` (``lambda_i = [F_PM_x, F_PM_y, F_DP_x, F_DP_y, N, T]``, global
components) form a block-banded linear system (:meth:`ChainSystem.system`) that CasADi's
sparse QR solves with cost linear in N (no dense inverse).

With a tail, the last pig rests on a dolly sliding on the fixed belt-tailpiece rail, treated
as a dolly on an MBC that stands still at ``ChainOptions.tail_rail`` (five more unknowns,
no rotation equation: the rail holds the dolly's heading).

The sign problem (end of sec. 4.3): friction depends on ``|N|``. The smoothed model replaces
``|N|`` by the smooth abs with the force scale and solves the resulting equations by a fixed
number of Newton steps (each a linearization ``|N| ~ s N + r``, starting from ``s = r = 0``),
unrolled in the expression graph (:meth:`ChainSystem.solve`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from chs_ocp.config.params import GRAVITY, ModelParams
from chs_ocp.physics import mbc, smooth
from chs_ocp.physics.chain_names import link_outputs
from chs_ocp.physics.dolly import end_zone_friction, pin_loads
from chs_ocp.physics.kinematics import link_kinematics
from chs_ocp.physics.relaxed import (
    bristle,
    lateral_rates,
    n_extra_states,
    relaxation_length,
    slip_rate,
)
from chs_ocp.physics.terrain import (
    TRACK_FORCE_OUTPUTS,
    TractionMethod,
    check_free,
    pressure,
    track_forces,
)

__all__ = ["ChainOptions", "ChainSystem"]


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
    free_floor : tuple of str
        Floor keys (:data:`chs_ocp.physics.terrain.FLOOR_KEYS`) left free: every function of
        the chain that depends on them takes a last input ``floor`` (their values, in this
        order, units of ``[terrain]``) instead of reading the model file's values.
    """

    exact: bool = False
    traction: TractionMethod = "closed_form"
    gauss_nodes: int = 16
    dolly_iterations: int = 3
    tail_rail: tuple[float, float, float] = (0.0, 0.0, 0.0)
    free_floor: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "free_floor", check_free(self.free_floor))
        if self.traction not in ("closed_form", "gauss"):
            raise ValueError(f"traction must be 'closed_form' or 'gauss', got {self.traction!r}")
        if self.gauss_nodes < 2:
            raise ValueError(f"gauss_nodes must be >= 2, got {self.gauss_nodes}")
        if self.dolly_iterations < 1:
            raise ValueError(f"dolly_iterations must be >= 1, got {self.dolly_iterations}")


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


class ChainSystem:
    """Symbolic pieces of one chain, shared by the functions of
    :func:`chs_ocp.physics.chain.build_chain`.

    Parameters
    ----------
    params : ModelParams
        The model (``n_mbc >= 1``, with or without a tail).
    options : ChainOptions
        Exact or smoothed, traction integral, tail rail pose.
    """

    def __init__(self, params: ModelParams, options: ChainOptions) -> None:
        self.params = params
        self.n = n = params.n_mbc
        self.n_links = n - 1 + int(params.tail)
        self.size = 9 * n - 6 + (5 if params.tail else 0)
        self.eps_v = 0.0 if options.exact else params.smoothing.velocity
        self.eps_f = 0.0 if options.exact else params.smoothing.force
        self.eps_d = 0.0 if options.exact else params.smoothing.dolly_velocity
        self.relaxed = params.formulation.name == "relaxed" and not options.exact
        self.plant = ca.SX.sym("x", 6 * n)
        self.extra = ca.SX.sym("xe", n_extra_states(params) if self.relaxed else 0)
        self.x = ca.vertcat(self.plant, self.extra)  # the state: plant, then extra states
        self.u = ca.SX.sym("u", 2 * n)
        self.free_floor = options.free_floor
        self.floor = ca.SX.sym("floor", len(options.free_floor))
        self.s = ca.SX.sym("s", self.n_links)
        self.r = ca.SX.sym("r", self.n_links)
        self.poses = [self.plant[6 * j : 6 * j + 3] for j in range(n)]
        self.nus = [self.plant[6 * j + 3 : 6 * j + 6] for j in range(n)]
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
            # the seed's smoothed Coulomb sign; the relaxed formulation's bristle instead
            "sign_v": ca.SX(0) if self.relaxed else smooth.sign(v_d, self.eps_d),
            "weight": (p.dolly.mass + 0.5 * p.pig.mass) * GRAVITY,
        }

    def _ground(self, j: int, options: ChainOptions) -> dict:
        """Track forces of MBC ``j`` with its vertical pin and dolly loads."""
        p, n = self.params, self.n
        m = p.mbcs[j]
        e_d = self.links[j - 1]["e_D"] if j > 0 else None
        sigma = pressure(m, m.mass * GRAVITY, pin_loads(p, j, e_d)).as_list()
        fn = track_forces(p.terrain, m, self.eps_v, options.traction, options.gauss_nodes,
                          self.relaxed, self.free_floor)
        inputs = [self.nus[j], self.u[2 * j : 2 * j + 2], ca.vertcat(*sigma)]
        if self.relaxed:
            rates = self.slip_rates(j)
            slips = self.extra[2 * j : 2 * j + 2] + p.formulation.slip_damping_time * rates
            inputs += [slips, self.extra[2 * (n + j) : 2 * (n + j) + 2]]
        if self.free_floor:
            inputs.append(self.floor)
        return dict(zip(TRACK_FORCE_OUTPUTS, fn(*inputs), strict=True))

    def slip_rates(self, j: int):
        """Relaxed: ``ds/dt`` of the two slip states of MBC ``j`` (right, left)."""
        p, m = self.params, self.params.mbcs[j]
        vx, omega = self.nus[j][0], self.nus[j][2]
        ground = (vx + 0.5 * m.tread * omega, vx - 0.5 * m.tread * omega)
        length = relaxation_length(p.formulation, m)
        return ca.vertcat(*[slip_rate(self.u[2 * j + k], ground[k], self.extra[2 * j + k],
                                      self.eps_v, length) for k in range(2)])

    def bristles(self, magnitudes) -> tuple[list, list]:
        """Relaxed: friction forces and bristle rates of the dollies for the normal-force
        magnitudes ``|N|`` (:func:`chs_ocp.physics.relaxed.bristle`)."""
        first = 4 * self.n
        if self.params.dolly.end_zone_friction == 0.0:  # frictionless dollies: no bristle
            zeros = [ca.SX(0)] * len(self.links)
            return zeros, list(zeros)
        pairs = [bristle(self.params.formulation, self.extra[first + j], link["v_D"],
                         link["mu"] * (magnitudes[j] + link["weight"]))
                 for j, link in enumerate(self.links)]
        return [f for f, _ in pairs], [zdot for _, zdot in pairs]

    def system(self, s, r, forces=None):
        """Assemble ``A w = b`` for the linearization ``|N_k| = s_k N_k + r_k``.

        Relaxed: the dolly friction is the bristle force on the right-hand side, with the
        capacities at ``|N_k| = r_k`` (``s`` unused), or the given ``forces`` (one per dolly:
        the friction on each MBC along its axis, e.g. an optimizer's variables)."""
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
        if self.relaxed:
            frictions = self.bristles(r)[0] if forces is None else ca.vertsplit(forces)
            for j, force in enumerate(frictions):
                theta_b = self.links[j]["theta_b"]
                if not self.links[j]["tail"]:
                    b[9 * (j + 1)] += force  # on MBC j+1 along its axis
                b[9 * j + 6 : 9 * j + 8] -= force * ca.vertcat(ca.cos(theta_b), ca.sin(theta_b))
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
        """Unknown vector of the smoothed model after ``iterations`` Newton solves (relaxed:
        fixed-point solves, the bristle capacities at the previous ``|N|``)."""
        s = ca.DM.zeros(self.n_links)
        r = ca.DM.zeros(self.n_links)
        w = w_prev = None
        magnitudes = r  # relaxed: the |N| of the bristle capacities of the last solve
        for _ in range(iterations if self.n_links else 1):
            w_prev, magnitudes = w, r
            w = _solve(*self.system(s, r))
            normal_forces = self.normal_forces(w)
            if self.relaxed:
                r = smooth.abs_(normal_forces, self.eps_f)
                continue
            s = smooth.abs_slope(normal_forces, self.eps_f)
            r = smooth.abs_(normal_forces, self.eps_f) - s * normal_forces
        if self.relaxed:  # the bristle forces and rates of that last solve, built once
            self.dolly_forces, self.bristle_rates = self.bristles(magnitudes)
        if w_prev is None:
            residual = ca.SX(0)
        else:
            residual = ca.mmax(ca.fabs(self.normal_forces(w) - self.normal_forces(w_prev)))
        return w, residual

    def normal_forces(self, w):
        """Dolly normal forces ``N`` picked from the unknown vector."""
        return ca.vertcat(*[w[9 * j + 3 + 4] for j in range(self.n_links)])

    def xdot(self, w):
        """State derivative from the unknown vector (then the extra states' rates)."""
        parts = []
        for j in range(self.n):
            parts += mbc.pose_rates(self.poses[j][2], self.nus[j])
            parts.append(w[9 * j : 9 * j + 3])
        if self.relaxed:
            parts += self.extra_rates(self.bristle_rates)
        return ca.vertcat(*parts)

    def extra_rates(self, bristle_rates) -> list:
        """Rates of the slips, the filtered sliding velocities and the bristles (relaxed), the
        bristles' given (:meth:`bristles`)."""
        p, n, xe = self.params, self.n, self.extra
        slips, lateral = [], []
        for j in range(n):
            slips += ca.vertsplit(self.slip_rates(j))
            vy, omega = self.nus[j][1], self.nus[j][2]
            lateral += lateral_rates(vy, omega, xe[2 * (n + j)], xe[2 * (n + j) + 1],
                                     p.formulation.lateral_time)
        return [*slips, *lateral, *bristle_rates]

    def output_values(self, w, residual) -> list:
        """Values of :func:`chs_ocp.physics.chain_names.output_names`, in order."""
        values = [self.ground[j][name] for j in range(self.n) for name in TRACK_FORCE_OUTPUTS]
        for j, link in enumerate(self.links):
            forces = w[9 * j + 3 : min(9 * j + 9, self.size)]
            normal_force = forces[4]
            friction = (self.dolly_forces[j] if self.relaxed else
                        link["sign_v"] * link["mu"] * (smooth.abs_(normal_force, self.eps_f)
                                                       + link["weight"]))
            by_name = {
                "theta_P": link["s"][1], "e_D": link["e_D"], "v_D": link["v_D"],
                "N": normal_force, "mu_D": link["mu"], "f_D": friction,
                "F_PM_x": forces[0], "F_PM_y": forces[1],
                "F_DP_x": forces[2], "F_DP_y": forces[3],
                "T": None if link["tail"] else forces[5],
            }
            values += [by_name[name] for name, _ in link_outputs(link["tail"])]
        values.append(residual)
        return values
