"""The dollies' Coulomb law as complementarity constraints of the trajectory optimizer.

The relaxed formulation's dolly bristle (:mod:`chs_ocp.physics.relaxed`) is exact Coulomb
friction within its sliding deflection ``F_c / sigma0`` (6 mm at the model files' rail): a
few millimetres of relative motion of two MBCs flip the friction force by ``2 F_c``. For a
simulator that is a well-conditioned state; for an NLP solver it is a nearly discontinuous
function of the trajectory, and IPOPT stalls on it (``docs/formulation.md``, "The
optimizer"). :func:`complementarity_dae` states the same law the way optimizers take dry
friction: per dolly and collocation point the friction force ``f`` and the sliding speeds
``v+, v- >= 0`` are algebraic variables, with::

    v_D(x) = v+ - v-,    -F_c <= f <= F_c,    F_c = mu(e_D) (|N| + W)
    v+ (F_c - f) <= tau,  v- (F_c + f) <= tau         (Scholtes' relaxation)

so a sliding dolly (``v+`` or ``v- > 0``) carries ``f = +-F_c`` against its motion and a
sticking one any force within its capacity - the ``sigma0 -> infinity`` limit of the bristle,
the exact Coulomb law of sec. 4.3-4.4 that both formulations approximate. ``f`` enters the
chain's free-body equations as the bristle force does (:attr:`ChainFunctions.friction_system`);
the bristle states themselves are held (rate 0). ``tau`` is scaled: the products are divided
by ``0.1 m/s x W`` (``W`` the dolly's own weight, ``(m_D + m_P / 2) g``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from chs_ocp.config.params import GRAVITY
from chs_ocp.ocp.statement import OCP
from chs_ocp.ocp.transcription import SemiExplicitDAE
from chs_ocp.physics import smooth
from chs_ocp.physics.free_body import unknown_scales

__all__ = ["SPEED_SCALE", "complementarity_dae"]

SPEED_SCALE = 0.1
"""Scale of the sliding speeds ``v+, v-`` [m/s] (of the optimizer's variables and of ``tau``)."""


def complementarity_dae(problem: OCP) -> SemiExplicitDAE:
    """:meth:`OCP.augmented_dae` with the dollies' Coulomb law as complementarity constraints.

    Parameters
    ----------
    problem : OCP
        With ``dolly_friction = "complementarity"`` (a relaxed model with dollies, checked by
        :class:`OCP`) and its relaxation ``complementarity`` (``tau``, scaled, see the module
        docstring).

    Returns
    -------
    SemiExplicitDAE
        Algebraic variables ``[w; f / W; v+ / 0.1; v- / 0.1]`` (``w`` those of
        :meth:`OCP.augmented_dae`), the free-body residual and ``v_D = v+ - v-`` as ``alg``,
        the bounds and products as ``path``; the rates those of :meth:`OCP.augmented_dae`
        with the bristles held.
    """
    model = problem.model
    params, n_d = model.params, model.params.n_pig
    fns = model.functions()
    base = problem.augmented_dae()
    n_w = base.guess.size1_out(0)
    scale = unknown_scales(model)
    weight = (params.dolly.mass + 0.5 * params.pig.mass) * GRAVITY
    z = ca.SX.sym("z", model.nx + model.nu)
    a = ca.SX.sym("a", model.nu)
    w = ca.SX.sym("w", n_w + 3 * n_d)
    x, vt = z[: model.nx], z[model.nx :]
    unknowns = w[:n_w] * scale
    force = w[n_w : n_w + n_d] * weight
    ahead = w[n_w + n_d : n_w + 2 * n_d] * SPEED_SCALE
    back = w[n_w + 2 * n_d :] * SPEED_SCALE
    normal = ca.vertcat(*[unknowns[9 * j + 7] for j in range(n_d)])
    magnitude = smooth.abs_(normal, params.smoothing.force)
    lhs, rhs = fns.friction_system(x, vt, magnitude, force)
    v_d, mu_d = fns.dollies(x)
    residual = ca.vertcat((ca.mtimes(lhs, unknowns) - rhs) / problem.residual_rows(),
                          (v_d - (ahead - back)) / SPEED_SCALE)
    held = np.ones(model.nx + model.nu)  # the bristles: the last extra states
    held[model.n_plant + 4 * model.n_mbc : model.nx] = 0.0
    zdot = base.rhs(z, a, w[:n_w]) * held
    capacity = mu_d * (magnitude + weight)
    products = SPEED_SCALE * weight
    path = ca.vertcat(ahead / SPEED_SCALE, back / SPEED_SCALE, (capacity - force) / weight,
                      (capacity + force) / weight, ahead * (capacity - force) / products,
                      back * (capacity + force) / products)
    lower = np.r_[np.zeros(4 * n_d), np.full(2 * n_d, -np.inf)]
    upper = np.r_[np.full(4 * n_d, np.inf), np.full(2 * n_d, problem.complementarity)]
    out = model.outputs()(x=x, u=vt)
    friction = ca.vertcat(*[out[f"f_D_{k}"] for k in range(2, n_d + 2)])
    guess = ca.vertcat(base.guess(z, a), friction / weight, ca.fmax(v_d, 0.0) / SPEED_SCALE,
                       ca.fmax(-v_d, 0.0) / SPEED_SCALE)
    return SemiExplicitDAE(
        rhs=ca.Function("ocp_coulomb_rhs", [z, a, w], [zdot], ["z", "a", "w"], ["zdot"]),
        alg=ca.Function("ocp_coulomb_alg", [z, a, w], [residual], ["z", "a", "w"], ["res"]),
        guess=ca.Function("ocp_coulomb_guess", [z, a], [guess], ["z", "a"], ["w"]),
        path=(ca.Function("ocp_coulomb_path", [z, a, w], [path], ["z", "a", "w"], ["g"]),
              lower, upper),
    )
