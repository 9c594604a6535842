"""Track-terrain interaction of one MBC: pressure, traction, resistances (eqs. 4.1-4.23).

Frames and signs: body frame x forward, y left, z up; yaw rate ``omega > 0`` counter-clockwise.
The right track runs at ``y = -B/2``, so its ground speed is ``V_R = v_x + omega B/2`` and the
left track's is ``V_L = v_x - omega B/2`` (eq. 4.12). ``x`` along the track is measured from
the geometric centre, forward positive.

Everything here is plain arithmetic on CasADi SX (the pressure also works on floats), collected
by :func:`track_forces` into one named ``casadi.Function``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from chs_ocp.config.params import MBCParams, TerrainParams
from chs_ocp.physics import smooth

TractionMethod = Literal["closed_form", "gauss"]
"""How the shear integral of eq. 4.16 is evaluated: exact closed form, or Gauss-Legendre."""

#: Below this scaled slip z = |i| l / K the series of the traction kernels is used.
_SERIES_Z = 1.0
_SERIES_TERMS = 18

FLOOR_KEYS = ("cohesion", "friction_angle_deg", "shear_modulus", "mu_x", "mu_y")
"""The floor keys of ``[terrain]`` the track forces read: the parameters that may be left
free (:func:`track_forces` ``free``), e.g. for their estimation from a logged run."""

TRACK_FORCE_OUTPUTS = (
    "F_R", "F_L", "R_R", "R_L", "F_lat", "M_r", "slip_R", "slip_L", "d", "R_t", "V_R", "V_L",
)
"""Names of the outputs of :func:`track_forces`, in order."""


@dataclass(frozen=True)
class Pressure:
    """Linear normal pressure under both tracks, ``sigma(x) = sigma0 + sigma1 x`` (eqs. 4.10-4.11).

    Attributes
    ----------
    sigma0_R, sigma1_R, sigma0_L, sigma1_L : float or casadi.SX
        Pressure at the track centre [Pa] and its slope [Pa/m], right and left track.
    """

    sigma0_R: object
    sigma1_R: object
    sigma0_L: object
    sigma1_L: object

    def as_list(self) -> list:
        """``[sigma0_R, sigma1_R, sigma0_L, sigma1_L]``, the ``sigma`` input of track_forces."""
        return [self.sigma0_R, self.sigma1_R, self.sigma0_L, self.sigma1_L]

    def end_pressures(self, length: float) -> tuple:
        """Pressures at the four track ends ``(R front, R rear, L front, L rear)`` [Pa]."""
        h = 0.5 * length
        return (
            self.sigma0_R + self.sigma1_R * h,
            self.sigma0_R - self.sigma1_R * h,
            self.sigma0_L + self.sigma1_L * h,
            self.sigma0_L - self.sigma1_L * h,
        )


@dataclass(frozen=True)
class Floor:
    """The floor values the track forces read (:data:`FLOOR_KEYS`), numbers or CasADi
    symbols; units as in :class:`chs_ocp.config.params.TerrainParams`."""

    cohesion: object
    friction_angle_deg: object
    shear_modulus: object
    mu_x: object
    mu_y: object

    @property
    def friction_angle(self):
        """phi [rad]."""
        return self.friction_angle_deg * (math.pi / 180.0)

    @classmethod
    def of(cls, terrain: TerrainParams, free: Sequence[str] = (), values=None) -> Floor:
        """The floor of ``terrain`` with the keys ``free`` (of :data:`FLOOR_KEYS`) taken from
        ``values`` (a CasADi vector of ``len(free)``, in that order) instead."""
        floor = {key: getattr(terrain, key) for key in FLOOR_KEYS}
        for k, key in enumerate(check_free(free)):
            floor[key] = values[k]
        return cls(**floor)


def check_free(free: Sequence[str]) -> tuple[str, ...]:
    """``free`` as a tuple, checked: floor keys (:data:`FLOOR_KEYS`), each once.

    Raises
    ------
    ValueError
        Naming the key that is not a floor key, or is given twice.
    """
    free = tuple(free)
    for key in free:
        if key not in FLOOR_KEYS:
            raise ValueError(f"{key!r} is not a floor key: expected one of "
                             f"{', '.join(FLOOR_KEYS)}")
    if len(set(free)) != len(free):
        raise ValueError(f"a floor key is given twice in {', '.join(free)}")
    return free


def pressure(mbc: MBCParams, weight, vertical_loads: Sequence[tuple[object, object]] = ()):
    """Normal pressure under the tracks from static equilibrium (eqs. 4.2-4.11).

    Parameters
    ----------
    mbc : MBCParams
        Geometry (track length ``l``, width ``w``, tread ``B``) and CG offsets ``e_x, e_y``.
    weight : float or casadi.SX
        Weight ``W_M`` of the MBC acting at its CG [N].
    vertical_loads : sequence of (F_z, x)
        Vertical forces on the MBC from the pins (upward positive, so a pig resting on the MBC
        gives ``F_z < 0``) [N], and their body-frame x position [m]; pins lie on the centre
        line. E.g. the dolly at ``x = e_D`` and the rear pin at ``x = -e_r``.

    Returns
    -------
    Pressure
        Linear pressure of each track.

    Notes
    -----
    Force and moment balance (4.3-4.4) with the linear line load (4.2) give
    ``int p dx = W - sum F_z`` and ``int x p dx = W e_x - sum F_z x``, hence
    ``P_f + P_r = 2 int p / l`` and ``P_f - P_r = 12 int x p / l^2`` (4.5-4.6). The lateral
    weight shift is the couple ``P_L = -P_R = W e_y / B`` (4.8-4.9), spread uniformly over
    each track (4.10-4.11). Following assumption (2) of sec. 4.3 the horizontal pin forces do
    not enter (hitch heights ``h_f = h_r = 0``).
    """
    length, width, tread = mbc.track_length, mbc.track_width, mbc.tread
    total = weight
    moment = weight * mbc.cg_offset_x
    for fz, x in vertical_loads:
        total = total - fz
        moment = moment - fz * x
    p0 = total / length  # line load of both tracks at the centre [N/m]
    p1 = 12.0 * moment / length**3  # its slope [N/m^2]
    shift = weight * mbc.cg_offset_y / tread / (length * width)  # P_L / (l w) [Pa]
    return Pressure(
        sigma0_R=p0 / (2.0 * width) - shift,
        sigma1_R=p1 / (2.0 * width),
        sigma0_L=p0 / (2.0 * width) + shift,
        sigma1_L=p1 / (2.0 * width),
    )


def shear_kernels(z):
    """Traction kernels ``q1(z), q2(z)`` of the closed-form shear integral (eq. 4.16).

    ``q1 = (z - 1 + e^-z)/z^2`` and ``q2 = (z^2/2 - 1 + (1+z) e^-z)/z^3`` with their removable
    singularity at ``z = 0`` handled by the series ``q1 = sum (-1)^(m+1) z^(m-1)/(m+1)!`` and
    ``q2 = sum (-1)^(m+1) (m+1) z^(m-1)/(m+2)!`` for ``z < 1`` (relative error < 1e-15).

    Parameters
    ----------
    z : casadi.SX
        Scaled slip ``|i| l / K >= 0``.
    """
    small = z < _SERIES_Z
    zs = ca.fmin(z, _SERIES_Z)
    series1, series2 = 0.0, 0.0
    for m in range(_SERIES_TERMS, 0, -1):  # Horner-free but short: terms shrink like 1/m!
        sgn = 1.0 if m % 2 else -1.0
        series1 = series1 + sgn * zs ** (m - 1) / math.factorial(m + 1)
        series2 = series2 + sgn * (m + 1) * zs ** (m - 1) / math.factorial(m + 2)
    zl = ca.fmax(z, _SERIES_Z)
    emz = ca.exp(-zl)
    closed1 = (zl - 1.0 + emz) / zl**2
    closed2 = (0.5 * zl**2 - 1.0 + (1.0 + zl) * emz) / zl**3
    return ca.if_else(small, series1, closed1), ca.if_else(small, series2, closed2)


def tractive_effort(
    terrain: TerrainParams,
    mbc: MBCParams,
    sigma0,
    sigma1,
    vt,
    v,
    eps: float,
    method: TractionMethod = "closed_form",
    gauss_nodes: int = 16,
    slip=None,
):
    """Tractive effort of one track with slip (eqs. 4.12-4.17).

    ``F = sign(V_t - V) w int (c + sigma tan phi)(1 - exp(-j/K)) dx`` with the shear
    displacement ``j = |i| (l/2 - sign(V_t) x)`` (4.15) and slip ``i = 1 - V/V_t`` (4.14).

    Parameters
    ----------
    terrain, mbc : TerrainParams or Floor, MBCParams
        Soil (c, phi, K) and track (l, w).
    sigma0, sigma1 : casadi.SX
        Track pressure at the centre [Pa] and slope [Pa/m].
    vt : casadi.SX
        Track speed relative to the hull ``V_t`` [m/s].
    v : casadi.SX
        Track speed relative to the ground ``V`` [m/s].
    eps : float
        Velocity smoothing scale [m/s]; 0 for the exact model.
    method : {"closed_form", "gauss"}
        Closed form of the integral (default, exact), or Gauss-Legendre quadrature.
    gauss_nodes : int
        Number of quadrature nodes for ``method="gauss"``.
    slip : casadi.SX, optional
        The signed slip ``(V_t - V) / sqrt(V_t^2 + eps^2)`` given instead of computed from
        ``vt`` and ``v``: the slip state of the relaxed formulation
        (:mod:`chs_ocp.physics.relaxed`), whose fixed point is this quasi-static slip.

    Returns
    -------
    casadi.SX
        Tractive effort [N], positive forward.

    Notes
    -----
    Slip is regularized as ``|i| = |V_t - V| / sqrt(V_t^2 + eps^2)``: for ``V_t -> 0`` with
    ``V != 0`` it grows without bound and F tends to ``F_max`` (4.17); for ``V_t = V = 0`` the
    force is zero. The direction of shear (``sign(V_t)`` in 4.15) is blended smoothly between
    the forward and reverse closed forms with the smooth sign of ``V_t``; both limits agree at
    ``V_t = 0`` (both are ``F_max``), so the blend is exact away from ``|V_t| ~ eps``.

    With ``xi = l/2 - d x`` (``d = +-1``) and ``z = |i| l / K`` the integral is
    ``F = w (V_t - V) (l/(K D)) [(a + b d l/2) l q1(z) - b d l^2 q2(z)]`` where
    ``a = c + sigma0 tan phi``, ``b = sigma1 tan phi``, ``D = sqrt(V_t^2 + eps^2)``; writing it
    with the factor ``V_t - V`` (instead of ``sign(V_t - V)``) keeps F smooth through zero slip.
    """
    length, width = mbc.track_length, mbc.track_width
    phi = terrain.friction_angle
    tan_phi = ca.tan(phi) if isinstance(phi, ca.SX) else math.tan(phi)
    a = terrain.cohesion + sigma0 * tan_phi
    b = sigma1 * tan_phi
    if slip is None:
        vs = vt - v
        rate = length / (terrain.shear_modulus * smooth.abs_floor(vt, eps))  # z per unit |vs|
    else:  # the same products vs * rate and |vs| * rate from the slip state
        vs, rate = slip, length / terrain.shear_modulus
    blend = smooth.sign(vt, eps)
    if method == "closed_form":
        q1, q2 = shear_kernels(rate * ca.fabs(vs))

        def integral(d):
            return (a + b * d * 0.5 * length) * length * q1 - b * d * length**2 * q2

        shear = integral(1.0) * 0.5 * (1.0 + blend) + integral(-1.0) * 0.5 * (1.0 - blend)
        return width * vs * rate * shear
    if method == "gauss":
        nodes, weights = np.polynomial.legendre.leggauss(gauss_nodes)
        xs = 0.5 * length * nodes
        ws = 0.5 * length * weights
        slip = ca.fabs(vs) * rate / length  # |i| / K [1/m]

        def integral(d):
            total = 0.0
            for x, wgt in zip(xs, ws, strict=True):
                tau_max = a + b * x
                total = total - wgt * tau_max * ca.expm1(-slip * (0.5 * length - d * x))
            return total

        shear = integral(1.0) * 0.5 * (1.0 + blend) + integral(-1.0) * 0.5 * (1.0 - blend)
        return width * ca.sign(vs) * shear
    raise ValueError(f"method must be 'closed_form' or 'gauss', got {method!r}")


def track_forces(
    terrain: TerrainParams,
    mbc: MBCParams,
    eps: float,
    method: TractionMethod = "closed_form",
    gauss_nodes: int = 16,
    relaxed: bool = False,
    free: Sequence[str] = (),
) -> ca.Function:
    """Build the track-terrain forces of one MBC as a named ``casadi.Function``.

    Parameters
    ----------
    terrain, mbc : TerrainParams, MBCParams
        Soil and machine parameters.
    eps : float
        Velocity smoothing scale [m/s] of every sign/abs; 0 builds the exact model.
    method, gauss_nodes
        Traction integral evaluation, see :func:`tractive_effort`.
    relaxed : bool
        The relaxed formulation (:mod:`chs_ocp.physics.relaxed`): two more inputs, ``slip =
        [s_R, s_L]`` (the slip states, used by the traction instead of the quasi-static slip)
        and ``lateral = [v_yf, omega_f]`` (the sliding velocities behind the lateral
        compliance, used by ``F_lat`` and ``M_r`` instead of ``v_y, omega``).
    free : sequence of str
        Floor keys (:data:`FLOOR_KEYS`) read from a last input ``floor`` (``len(free)``, in
        this order, units of ``[terrain]``) instead of ``terrain``: the same forces as
        functions of those parameters.

    Returns
    -------
    casadi.Function
        ``track_forces(v, Vt, sigma)`` with inputs ``v = [v_x, v_y, omega]`` (body-frame
        velocity of the geometric centre, [m/s, m/s, rad/s]), ``Vt = [V_tR, V_tL]`` [m/s],
        ``sigma = [sigma0_R, sigma1_R, sigma0_L, sigma1_L]`` [Pa, Pa/m] (see
        :class:`Pressure`), and scalar outputs named in :data:`TRACK_FORCE_OUTPUTS`:
        tractive efforts ``F_R, F_L`` [N] (4.16), longitudinal resistances ``R_R, R_L`` [N]
        (4.18, positive when opposing forward motion), lateral resistance ``F_lat`` [N] along
        body y (4.20), turning-resistance moment ``M_r`` [N m] about z (4.21), slips
        ``slip_R, slip_L`` [-] (4.14, the regularized slip the traction uses:
        ``(V_t - V) / sqrt(V_t^2 + eps^2)`` with the sign of ``V_t``, so a stopped track dragged
        along reports a large slip), instantaneous-centre shift ``d`` [m] (4.22, clamped to the
        track), turning radius ``R_t = sqrt(v_x^2 + v_y^2) / |omega|`` [m] (4.23 with the
        unclamped ``d = -v_y/omega``: the radius of the path of the centre; ``inf`` when
        ``omega = 0``) and the track ground speeds ``V_R, V_L`` [m/s] (4.12).

    Notes
    -----
    Lateral resistance and turning moment use the integral form of 4.19-4.21,
    ``F_lat = -mu_y int p(x) sign(v_y + omega x) dx`` and
    ``M_r = -mu_y int x p(x) sign(v_y + omega x) dx`` with ``p = w (sigma_R + sigma_L)``, which
    reproduces the piecewise form of the seed with the clamp ``-l/2 <= d <= l/2`` and covers
    ``omega = 0``; see :func:`chs_ocp.physics.smooth.sign_moments`.
    """
    free = check_free(free)
    values = ca.SX.sym("floor", len(free))
    terrain = Floor.of(terrain, free, values)
    v = ca.SX.sym("v", 3)
    vt = ca.SX.sym("Vt", 2)
    sigma = ca.SX.sym("sigma", 4)
    slips = ca.SX.sym("slip", 2) if relaxed else None
    lateral = ca.SX.sym("lateral", 2) if relaxed else None
    vx, vy, omega = v[0], v[1], v[2]
    length, width, half_tread = mbc.track_length, mbc.track_width, 0.5 * mbc.tread
    ground = {"R": vx + omega * half_tread, "L": vx - omega * half_tread}
    tracks = {"R": (vt[0], sigma[0], sigma[1]), "L": (vt[1], sigma[2], sigma[3])}
    out = {}
    for k, (side, (track_speed, s0, s1)) in enumerate(tracks.items()):
        speed = ground[side]
        slip = None if slips is None else slips[k]
        out[f"F_{side}"] = tractive_effort(
            terrain, mbc, s0, s1, track_speed, speed, eps, method, gauss_nodes, slip
        )
        load = width * length * s0  # w int sigma dx [N]
        out[f"R_{side}"] = terrain.mu_x * load * smooth.sign(speed, eps)  # eq. 4.18
        forward = ca.if_else(track_speed >= 0, 1.0, -1.0)
        quasi = (track_speed - speed) / smooth.abs_floor(track_speed, eps)
        out[f"slip_{side}"] = forward * (quasi if slip is None else slip)
        out[f"V_{side}"] = speed
    p0 = width * (sigma[0] + sigma[2])
    p1 = width * (sigma[1] + sigma[3])
    sliding_vy, sliding_omega = (vy, omega) if lateral is None else (lateral[0], lateral[1])
    g0, g1, g2 = smooth.sign_moments(sliding_vy, sliding_omega * length, eps)
    out["F_lat"] = -terrain.mu_y * length * (p0 * g0 + p1 * length * g1)
    out["M_r"] = -terrain.mu_y * length**2 * (p0 * g1 + p1 * length * g2)
    turning = ca.fabs(omega) > 0
    omega_safe = ca.if_else(turning, omega, 1.0)
    d = ca.fmin(ca.fmax(-vy / omega_safe, -0.5 * length), 0.5 * length)  # eq. 4.22
    out["d"] = ca.if_else(turning, d, 0.0)
    out["R_t"] = ca.if_else(turning, ca.sqrt(vx**2 + vy**2) / ca.fabs(omega_safe), ca.inf)
    inputs, names = [v, vt, sigma], ["v", "Vt", "sigma"]
    if relaxed:
        inputs, names = [*inputs, slips, lateral], [*names, "slip", "lateral"]
    if free:
        inputs, names = [*inputs, values], [*names, "floor"]
    return ca.Function("track_forces", inputs, [out[name] for name in TRACK_FORCE_OUTPUTS],
                       names, list(TRACK_FORCE_OUTPUTS))


def min_end_pressure(mbc: MBCParams, weight: float, vertical_loads=()) -> float:
    """Smallest pressure at any track end [Pa]; negative means a track end lifts off.

    Parameters
    ----------
    mbc : MBCParams
        Machine geometry and CG offsets.
    weight : float
        MBC weight [N].
    vertical_loads : sequence of (F_z, x)
        Pin loads as in :func:`pressure`, numeric.
    """
    ends = pressure(mbc, weight, vertical_loads).end_pressures(mbc.track_length)
    return float(min(ends))
