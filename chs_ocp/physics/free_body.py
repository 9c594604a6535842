"""The chain's free-body equations as a semi-explicit DAE: what implicit transcriptions collocate.

The model's ``f(x, V_t)`` (:mod:`chs_ocp.physics.chain`) solves the chain's linear system
``A(x, V_t, |N|) w = b(x, V_t, |N|)`` for the accelerations and constraint forces ``w`` (sec.
4.5-4.6). An implicit transcription (direct collocation in the trajectory optimizer, the
NMPC's dynamic prediction) keeps ``w`` as algebraic variables instead::

    dx/dt = rhs(x, V_t, w),     0 = alg(x, V_t, w) = (A w - b) / rows

so that its derivatives do not go through the sparse solve of ``f`` (3 MBCs: the Hessian of
the collocation equations is about 15 times cheaper, 84k against 1.25M operations per point).
``w = [nudot_1, lambda_1, nudot_2, ...]`` with ``lambda_i = [F_PM_x, F_PM_y, F_DP_x, F_DP_y,
N, T]`` is scaled to order one (:func:`unknown_scales`); the residual's rows are divided by
their largest coefficient at a reference state (:func:`residual_rows`). Its solution is the
model's ``f``.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from chs_ocp.config.params import GRAVITY
from chs_ocp.physics import mbc, smooth
from chs_ocp.physics.model import Model

__all__ = ["FreeBodyDAE", "free_body_dae", "residual_rows", "unknown_scales"]


class FreeBodyDAE(NamedTuple):
    """``dx/dt = rhs(x, u, w)``, ``0 = alg(x, u, w)``, ``w = guess(x, u)`` (SX Functions).

    ``x`` is the model state (nx,), ``u`` the track speeds (2N,) [m/s], ``w`` the scaled
    unknowns of the chain's system (:func:`unknown_scales`). A model with free floor keys
    (:class:`chs_ocp.physics.chain.ChainOptions` ``free_floor``) gives every function a last
    input ``floor``, the values of those keys.
    """

    rhs: ca.Function
    alg: ca.Function
    guess: ca.Function


def unknown_scales(model: Model) -> np.ndarray:
    """Scales of the chain's unknowns ``w``: 1 for the accelerations [m/s², rad/s²], the MBC
    weight ``m g`` for the forces [N], ``m g x 1 m`` for the dolly torque [N m]."""
    weight = model.params.mbcs[0].mass * GRAVITY
    per_link = [weight] * 5 + [weight * 1.0]
    scales = []
    for j in range(model.n_mbc):
        scales += [1.0, 1.0, 1.0]
        if j < model.params.n_pig:
            scales += per_link if j < model.n_mbc - 1 else per_link[:5]  # the tail: no T
    return np.array(scales)


def residual_rows(model: Model, x, u) -> np.ndarray:
    """Largest coefficient of every row of the chain's system at the state ``x`` (nx,) and
    track speeds ``u`` (2N,), in the scaled unknowns: the divisors of the DAE residual."""
    fns, scale = model.functions(), unknown_scales(model)
    zero = np.zeros(model.params.n_pig)
    return np.abs(np.array(fns.system(x, u, zero, zero)[0]) * scale).max(axis=1)


def free_body_dae(model: Model, rows: np.ndarray) -> FreeBodyDAE:
    """The model as its free-body DAE (module docstring).

    Parameters
    ----------
    model : Model
        The train (either formulation; relaxed: its slip, filter and bristle rates are taken
        at the algebraic normal forces ``N``). With free floor keys (``model.options
        .free_floor``) the DAE's functions take them as a last input ``floor``.
    rows : numpy.ndarray
        Divisors of the residual's rows (:func:`residual_rows`, of the model with its floor
        fixed).

    Returns
    -------
    FreeBodyDAE
    """
    params, n = model.params, model.n_mbc
    fns = model.functions()
    scale = unknown_scales(model)
    x = ca.SX.sym("x", model.nx)
    u = ca.SX.sym("u", model.nu)
    w = ca.SX.sym("w", scale.size)
    free = model.options.free_floor
    floor = [ca.SX.sym("floor", len(free))] if free else []
    unknowns = w * scale
    normal = ca.vertcat(*[unknowns[9 * j + 7] for j in range(params.n_pig)])
    eps = 0.0 if model.options.exact else params.smoothing.force
    if model.relaxed:  # the bristle capacities take |N| itself; the matrix has no friction
        lhs, rhs = fns.system(x, u, ca.DM.zeros(normal.numel()), smooth.abs_(normal, eps),
                                *floor)
    else:
        slope = smooth.abs_slope(normal, eps)
        lhs, rhs = fns.system(x, u, slope, smooth.abs_(normal, eps) - slope * normal, *floor)
    residual = (ca.mtimes(lhs, unknowns) - rhs) / rows
    rates = []
    for j in range(n):
        rates += [*mbc.pose_rates(x[6 * j + 2], x[6 * j + 3 : 6 * j + 6]),
                  unknowns[9 * j : 9 * j + 3]]
    extra = fns.extra_rates(x, u, smooth.abs_(normal, eps), *floor)  # relaxed, at the unknown N
    xdot = model.dynamics()(x, u, *floor)
    out = model.outputs()(x=x, u=u, **({"floor": floor[0]} if free else {}))
    parts = []
    for j in range(n):
        parts.append(xdot[6 * j + 3 : 6 * j + 6])
        if j < params.n_pig:
            pig, dolly = j + 1, j + 2
            parts += [out[f"{name}_{pig}"] for name in ("F_PM_x", "F_PM_y", "F_DP_x",
                                                         "F_DP_y")]
            parts.append(out[f"N_{dolly}"])
            if f"T_{dolly}" in out:
                parts.append(out[f"T_{dolly}"])
    floor_name = ["floor"] if free else []
    names = ["x", "u", "w", *floor_name]
    return FreeBodyDAE(
        rhs=ca.Function("free_body_rhs", [x, u, w, *floor], [ca.vertcat(*rates, extra)], names,
                        ["xdot"]),
        alg=ca.Function("free_body_alg", [x, u, w, *floor], [residual], names, ["res"]),
        guess=ca.Function("free_body_guess", [x, u, *floor], [ca.vertcat(*parts) / scale],
                          ["x", "u", *floor_name], ["w"]),
    )
