"""Smooth sign and abs, and the sign moments of a linear velocity field: one place for both.

Every discontinuity of the model (Coulomb friction of the tracks, lateral resistance, dolly
friction) goes through the functions of this module, so the choice of regularization is made
once. A scale ``eps == 0`` selects the exact (non-smoothed) function, so the same expressions
serve as the test oracle.

Choice of regularization
------------------------
The smooth sign is ``erf(sqrt(pi)/2 * v / eps)``: its slope at zero is ``1/eps`` (the same as
``tanh(v/eps)``, so ``eps`` has the usual meaning of a viscous-equivalent velocity scale), and it
differs from ``sign(v)`` by less than ``erfc(sqrt(pi)/2 * |v|/eps)``, i.e. by less than 1e-9
once ``|v| > 5 eps``: the model is exact once the sliding speed is well above ``eps``, and is
smoothed only near zero, as SEED-NOTES.md asks. The error function is chosen over ``tanh``
because ``erf``, ``u erf(u)`` and ``u**2 erf(u)`` have elementary antiderivatives, so the
lateral resistance and the turning moment of a linearly loaded track (eqs. 4.20-4.21) have
closed forms for the smoothed model as well as for the exact one (:func:`sign_moments`).
"""

from __future__ import annotations

import math

import casadi as ca

#: erf(_ERF_SCALE * u) has unit slope at u = 0.
_ERF_SCALE = math.sqrt(math.pi) / 2.0
_INV_SQRT_PI = 1.0 / math.sqrt(math.pi)

#: |delta| below which the Taylor series of the sign moments is used [-].
_TAYLOR_DELTA = 0.1
#: Number of Taylor terms (orders 0.._TAYLOR_ORDER) of the sign moments.
_TAYLOR_ORDER = 8
#: Beyond this distance (in units of the scaled velocity) erf(u) == sign(u) to 1e-17.
_SATURATION = 6.0
#: Floor of |v| in :func:`abs_floor` for the exact model [m/s].
_EXACT_FLOOR = 1e-12


def sign(v, eps: float):
    """Smooth sign of ``v``.

    Parameters
    ----------
    v : casadi.SX or float
        Argument (any unit).
    eps : float
        Smoothing scale, in the unit of ``v``; ``0`` gives the exact ``sign``.

    Returns
    -------
    casadi.SX or float
        ``erf(sqrt(pi)/2 v/eps)`` in (-1, 1), slope ``1/eps`` at 0; ``sign(v)`` if ``eps == 0``.
    """
    if eps < 0:
        raise ValueError(f"smoothing scale eps must be >= 0, got {eps}")
    if eps == 0:
        return ca.sign(v)
    return ca.erf(_ERF_SCALE * v / eps)


def abs_(v, eps: float):
    """Smooth absolute value ``v * sign(v, eps)`` (zero at zero, exact for ``|v| >> eps``).

    Parameters
    ----------
    v : casadi.SX or float
        Argument.
    eps : float
        Smoothing scale in the unit of ``v``; ``0`` gives ``|v|``.
    """
    if eps == 0:
        return ca.fabs(v)
    return v * sign(v, eps)


def abs_slope(v, eps: float):
    """Derivative of :func:`abs_` with respect to ``v`` (``sign(v)`` if ``eps == 0``).

    Parameters
    ----------
    v : casadi.SX or float
        Argument.
    eps : float
        Smoothing scale in the unit of ``v``.
    """
    if eps == 0:
        return ca.sign(v)
    scaled = _ERF_SCALE * v / eps
    return ca.erf(scaled) + 2.0 * _INV_SQRT_PI * scaled * ca.exp(-scaled * scaled)


def abs_floor(v, eps: float):
    """Positive regularized magnitude ``sqrt(v**2 + eps**2)`` for use in denominators.

    Parameters
    ----------
    v : casadi.SX or float
        Argument.
    eps : float
        Floor scale in the unit of ``v``; ``0`` gives ``max(|v|, 1e-12)`` (exact away from 0).
    """
    if eps == 0:
        return ca.fmax(ca.fabs(v), _EXACT_FLOOR)
    return ca.sqrt(v * v + eps * eps)


def sign_moments(v0, dv, eps: float):
    """Moments of the (smoothed) sign of a linear velocity field over a unit interval.

    Computes ``G_k = integral_{-1/2}^{1/2} s**k sign_eps(v0 + dv s) ds`` for ``k = 0, 1, 2``.
    With ``s = x / l`` along a track of length ``l``, ``v0 = v_y`` and ``dv = omega l``, these
    give the lateral resistance and turning moment of eqs. 4.19-4.22 in the integral form
    ``-int f(x) sign(v_y + omega x) dx``, which covers ``omega = 0`` and an instantaneous centre
    beyond the track ends (the clamp of 4.22) without special cases.

    Parameters
    ----------
    v0 : casadi.SX or float
        Sliding velocity at the interval centre [m/s].
    dv : casadi.SX or float
        Velocity difference between the interval ends (front minus rear) [m/s].
    eps : float
        Smoothing scale [m/s]; ``0`` gives the exact piecewise-linear moments.

    Returns
    -------
    tuple
        ``(G0, G1, G2)``, dimensionless.

    Notes
    -----
    Exact (``eps == 0``): with the sign change at ``s* = -v0/dv`` inside the interval,
    ``G0 = 2 v0/|dv|``, ``G1 = sign(dv) (1/4 - s*^2)``, ``G2 = (2/3) v0^3/(dv^2 |dv|)``;
    otherwise ``(sign(v0), 0, sign(v0)/12)``.

    Smoothed: with ``u = a (v0 + dv s)/eps`` (``a = sqrt(pi)/2``) the moments follow from the
    antiderivatives of ``u**k erf(u)``. Three regimes keep them accurate to round-off: a Taylor
    series in the scaled span for ``|delta| < 0.1``, the saturated value when the zero of the
    field lies more than 6 scaled units outside the interval, and the closed form otherwise.
    """
    if eps == 0:
        return _sign_moments_exact(v0, dv)
    ubar = _ERF_SCALE * v0 / eps
    delta = _ERF_SCALE * dv / eps
    taylor = _moments_taylor(ubar, delta)
    closed = _moments_closed(ubar, ca.if_else(ca.fabs(delta) < _TAYLOR_DELTA, 1.0, delta))
    sgn = ca.sign(ubar)
    saturated = (sgn, 0.0, sgn / 12.0)
    is_taylor = ca.fabs(delta) < _TAYLOR_DELTA
    is_saturated = ca.fabs(ubar) - 0.5 * ca.fabs(delta) > _SATURATION
    return tuple(
        ca.if_else(is_taylor, t, ca.if_else(is_saturated, s, c))
        for t, s, c in zip(taylor, saturated, closed, strict=True)
    )


def _sign_moments_exact(v0, dv):
    """Exact moments of ``sign(v0 + dv s)`` over ``s`` in ``[-1/2, 1/2]``."""
    inside = ca.fabs(v0) < 0.5 * ca.fabs(dv)
    dv_safe = ca.if_else(inside, dv, 1.0)
    ratio = v0 / dv_safe  # = -s*
    sgn_dv = ca.sign(dv_safe)
    sgn_v0 = ca.sign(v0)
    g0 = ca.if_else(inside, 2.0 * v0 / ca.fabs(dv_safe), sgn_v0)
    g1 = ca.if_else(inside, sgn_dv * (0.25 - ratio * ratio), 0.0)
    g2 = ca.if_else(inside, (2.0 / 3.0) * sgn_dv * ratio**3, sgn_v0 / 12.0)
    return g0, g1, g2


def _erf_antiderivatives(u):
    """Antiderivatives of ``erf(u)``, ``u erf(u)`` and ``u**2 erf(u)``."""
    erf = ca.erf(u)
    gauss = ca.exp(-u * u) * _INV_SQRT_PI
    e0 = u * erf + gauss
    e1 = 0.5 * ((u * u - 0.5) * erf + u * gauss)
    e2 = (u**3 * erf + (u * u + 1.0) * gauss) / 3.0
    return e0, e1, e2


def _moments_closed(ubar, delta):
    """Closed-form moments of ``erf(ubar + delta s)``; accurate for ``|delta| >= 0.1``."""
    front = _erf_antiderivatives(ubar + 0.5 * delta)
    rear = _erf_antiderivatives(ubar - 0.5 * delta)
    d0, d1, d2 = (f - r for f, r in zip(front, rear, strict=True))
    g0 = d0 / delta
    g1 = (d1 - ubar * d0) / delta**2
    g2 = (d2 - 2.0 * ubar * d1 + ubar * ubar * d0) / delta**3
    return g0, g1, g2


def _moments_taylor(ubar, delta):
    """Taylor series in ``delta`` of the moments of ``erf(ubar + delta s)``.

    Uses ``erf^(n)(u) = (2/sqrt(pi)) (-1)^(n-1) H_{n-1}(u) exp(-u^2)`` (physicists' Hermite
    polynomials) and ``int_{-1/2}^{1/2} s^m ds = 1/(2^m (m+1))`` for even ``m`` (0 for odd).
    """
    gauss = 2.0 * _INV_SQRT_PI * ca.exp(-ubar * ubar)
    derivs = [ca.erf(ubar)]
    h_prev, h = 0.0, 1.0  # H_{-1} (unused), H_0
    for n in range(1, _TAYLOR_ORDER + 1):
        derivs.append((-1.0) ** (n - 1) * h * gauss)
        h_prev, h = h, 2.0 * ubar * h - 2.0 * (n - 1) * h_prev
    moments = []
    for k in range(3):
        total = 0.0
        for n, deriv in enumerate(derivs):
            m = n + k
            if m % 2:
                continue
            total = total + deriv * delta**n / math.factorial(n) / (2.0**m * (m + 1))
        moments.append(total)
    return tuple(moments)
