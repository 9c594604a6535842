"""The relaxed contact formulation: extra states whose fixed points are the seed's contacts.

The seed's contacts are quasi-static: the track slip follows the speeds instantly (4.14-4.16),
the lateral resistance and turning moment jump with the sign of the sliding velocity
(4.19-4.22) and the dolly's Coulomb friction with the sign of its velocity (sec. 4.3-4.4).
Smoothed, these give time constants far below the train's dynamics (eigenvalues to -2e4 1/s:
the dolly friction is a ``mu W / eps_d ~ 3e7 N s/m`` damper near rest, the stopped-track
slip gain grows like ``1/eps_v``, the lateral sign gives ``mu_y g / eps_v ~ 330 1/s``). The
relaxed formulation (``[formulation] name = "relaxed"``) keeps the same forces in every steady
state and removes that stiffness with three physical compliances, each a state after the 6N
plant states (``docs/formulation.md`` derives them):

- **track slip** ``s`` per track (``s_R_i, s_L_i``): the shear transport along the contact,
  ``dj/dt + V_t dj/dxi = V_t - V`` with the profile ``j = xi s``, projected (Galerkin) on the
  contact length ``l``::

      sigma_r ds/dt = (V_t - V) - D s,   D = sqrt(V_t^2 + eps_v^2),   sigma_r = 2 l / 3

  Its fixed point ``s = (V_t - V) / D`` is the regularized slip of 4.14 the seed's traction
  uses, and the traction is 4.16 evaluated at ``s``. At ``V_t = 0`` it is well defined.
- **lateral compliance** (``vyf_i, wf_i``): the lateral resistance and turning moment are the
  seed's 4.19-4.22 at filtered sliding velocities, ``tau_l d(vyf)/dt = v_y - vyf`` and
  ``tau_l d(wf)/dt = omega - wf`` - the friction law in series with a lateral compliance of
  the track-soil contact (a Maxwell element); fixed point ``vyf = v_y, wf = omega``.
- **dolly bristle** ``z`` per dolly (``z_2 .. z_N``, then the tail dolly): the elasto-plastic
  model of Dupont, Hayward, Armstrong and Altpeter (2002), a deflection of the dolly's
  mounting on its rail::

      f = sigma0 z + sigma1 (1 - alpha) zdot,   zdot = v_D - alpha |v_D| z / z_ss,
      z_ss = F_c / sigma0,   F_c = mu(e_D) (|N| + (m_D + m_P / 2) g)

  with Dupont's transition ``alpha(z, v_D)`` (0 below the breakaway deflection and when
  unloading, 1 at ``z_ss``). In steady sliding ``f = sign(v_D) F_c``: the seed's Coulomb force
  with the end-zone coefficient, exactly, with no smoothing scale. Sticking under a constant
  force below ``F_c`` it holds ``z`` with ``v_D = 0``: no drift. ``f`` is a force on the
  right-hand side of the chain's free-body equations, so the chain matrix no longer depends on
  the friction (no sign problem of sec. 4.3). The damping is weighted by ``1 - alpha``, which
  keeps the bristle passive while sliding fast.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from chs_ocp.config.params import GRAVITY, FormulationParams, MBCParams, ModelParams

__all__ = ["bristle", "extra_state_names", "extra_state_scales", "lateral_rates",
           "n_extra_states", "relaxation_length", "slip_rate", "steady_extras"]


def n_extra_states(params: ModelParams) -> int:
    """Number of states after the 6N plant states: ``4N + n_dollies`` relaxed, else 0."""
    if params.formulation.name != "relaxed":
        return 0
    return 4 * params.n_mbc + params.n_mbc - 1 + int(params.tail)


def extra_state_names(params: ModelParams) -> tuple[str, ...]:
    """``s_R_1, s_L_1, ..., vyf_1, wf_1, ..., z_2, ..., z_N[, z_{N+1}]`` (relaxed), else ()."""
    if params.formulation.name != "relaxed":
        return ()
    n = params.n_mbc
    slips = [f"s_{side}_{i}" for i in range(1, n + 1) for side in ("R", "L")]
    lateral = [f"{name}_{i}" for i in range(1, n + 1) for name in ("vyf", "wf")]
    bristles = [f"z_{k}" for k in range(2, n + 1 + int(params.tail))]
    return (*slips, *lateral, *bristles)


def extra_state_scales(params: ModelParams) -> np.ndarray:
    """Typical magnitudes of the extra states (for the scaling of optimization variables).

    Slips 0.1 [-]; filtered sliding velocities 0.1 m/s and 0.1 rad/s; bristles the sliding
    deflection ``F_c / sigma0`` of a dolly carrying one MBC's weight, ``mu m g / sigma0`` [m].

    Returns
    -------
    numpy.ndarray, shape (n_extra_states(params),)
        Positive scales (empty for the seed's formulation).
    """
    if params.formulation.name != "relaxed":
        return np.zeros(0)
    n_dollies = n_extra_states(params) - 4 * params.n_mbc
    deflection = (params.dolly.friction * params.mbcs[0].mass * GRAVITY
                  / params.formulation.rail_stiffness)
    return np.concatenate([np.full(4 * params.n_mbc, 0.1),
                           np.full(n_dollies, max(deflection, 1e-6))])  # 0: frictionless


def relaxation_length(formulation: FormulationParams, mbc: MBCParams) -> float:
    """Relaxation length ``sigma_r`` of the track slip [m]: the given one, else ``2 l / 3``."""
    if formulation.relaxation_length is not None:
        return formulation.relaxation_length
    return 2.0 * mbc.track_length / 3.0


def slip_rate(track_speed, ground_speed, slip, eps: float, length: float):
    """``ds/dt = ((V_t - V) - sqrt(V_t^2 + eps^2) s) / sigma_r`` [1/s] of one track."""
    return ((track_speed - ground_speed) - ca.sqrt(track_speed**2 + eps**2) * slip) / length


def lateral_rates(vy, omega, vyf, wf, tau: float):
    """Rates of the filtered sliding velocities ``(d vyf/dt, d wf/dt)`` [m/s^2, rad/s^2]."""
    return (vy - vyf) / tau, (omega - wf) / tau


def _transition(z, v, z_ss, z_ba):
    """Dupont et al. (2002) ``alpha(z, v)``: C1 in ``|z|``, 0 when unloading."""
    size = ca.fabs(z)
    middle = 0.5 * (z_ss + z_ba)
    ramp = 0.5 * ca.sin(math.pi * (size - middle) / (z_ss - z_ba)) + 0.5
    alpha = ca.if_else(size <= z_ba, 0.0, ca.if_else(size >= z_ss, 1.0, ramp))
    return ca.if_else(z * v > 0, alpha, 0.0)


def bristle(formulation: FormulationParams, z, v_d, capacity):
    """Friction force of a dolly on its MBC (or rail) and the bristle rate.

    Parameters
    ----------
    formulation : FormulationParams
        ``rail_stiffness`` sigma0 [N/m], ``rail_damping`` sigma1 [N s/m], ``breakaway``.
    z : casadi.SX
        Bristle deflection [m].
    v_d : casadi.SX
        Dolly velocity along the MBC [m/s].
    capacity : casadi.SX
        Coulomb capacity ``F_c = mu(e_D) (|N| + W)`` [N], > 0.

    Returns
    -------
    force : casadi.SX
        Friction force on the MBC along its axis [N] (the dolly gets ``-force``).
    zdot : casadi.SX
        ``dz/dt`` [m/s].
    """
    sigma0 = formulation.rail_stiffness
    z_ss = capacity / sigma0
    alpha = _transition(z, v_d, z_ss, formulation.breakaway * z_ss)
    zdot = v_d - alpha * ca.fabs(v_d) * z / z_ss
    return sigma0 * z + formulation.rail_damping * (1.0 - alpha) * zdot, zdot


def steady_extras(params: ModelParams, x, u) -> np.ndarray:
    """The extra states at their fixed point for plant state ``x`` and inputs ``u``.

    Slips ``(V_t - V) / sqrt(V_t^2 + eps_v^2)``, filtered velocities equal to ``v_y, omega``,
    unloaded bristles (a dolly at rest in a steady state carries no friction force).

    Parameters
    ----------
    params : ModelParams
        The model (relaxed; an empty array otherwise).
    x : array_like, shape (6N,)
        Plant state.
    u : array_like, shape (2N,)
        Track speeds [m/s].

    Returns
    -------
    numpy.ndarray, shape (n_extra_states(params),)
    """
    if params.formulation.name != "relaxed":
        return np.zeros(0)
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    eps = params.smoothing.velocity
    slips, lateral = [], []
    for j, mbc in enumerate(params.mbcs):
        vx, vy, omega = x[6 * j + 3 : 6 * j + 6]
        for k, side in enumerate((1.0, -1.0)):
            track = u[2 * j + k]
            ground = vx + side * omega * 0.5 * mbc.tread
            slips.append((track - ground) / math.hypot(track, eps))
        lateral += [vy, omega]
    n_dollies = params.n_mbc - 1 + int(params.tail)
    return np.concatenate([slips, lateral, np.zeros(n_dollies)])
