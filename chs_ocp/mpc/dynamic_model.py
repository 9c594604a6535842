"""The NMPC's dynamic prediction model: the model file's chain over one control period.

The kinematic prediction (:mod:`chs_ocp.mpc.kinematic_model`) is a surrogate identified from
one steady turn. The dynamic prediction is the model itself - the track-terrain forces, the
slip, the pins and the dollies of the model file - integrated over one control period with
the track speeds held (the simulator's zero-order hold)::

    x_{k+1} = Phi(x_k, u_k)

``Phi`` is a CasADi integrator with a fixed number of steps, so it is a smooth, differentiable
``casadi.Function`` that a multiple-shooting program can call at every stage (and whose
derivatives CasADi generates). With the relaxed formulation (``[formulation] name =
"relaxed"``, :mod:`chs_ocp.physics.relaxed`) the 3-MBC train's fastest mode is 86 1/s
running and 106 1/s at rest with the tracks stopped (RK4's linear stability limit there:
26 ms), so explicit RK4 at 20 ms is stable with a margin and accurate (``docs/formulation.md``:
the 60 s turn within 1e-9 m at 10-25 ms): a 0.2 s period takes 10 steps. The seed's
formulation has modes to -3.6e4 1/s; it needs the implicit ``"collocation"`` integrator
(Radau), or steps below 0.1 ms.
"""

from __future__ import annotations

import math
from typing import Literal

import casadi as ca

from chs_ocp.physics.model import Model

__all__ = ["RK4_STEP", "dynamic_step"]

RK4_STEP = 0.02
"""Default RK4 step of the relaxed formulation [s]: 0.77 of the linear stability limit of the
3-MBC train at rest (26 ms; ``docs/formulation.md``: the 60 s turn within 1e-9 m at 10-25 ms)."""


def dynamic_step(
    model: Model,
    period: float,
    steps: int | None = None,
    method: Literal["rk", "collocation"] = "rk",
) -> ca.Function:
    """The model over one control period with the track speeds held: ``x_next = F(x, u)``.

    Parameters
    ----------
    model : Model
        The model file's model (relaxed: the extra states are part of ``x``).
    period : float
        Control period [s], > 0.
    steps : int, optional
        Integrator steps per period; default ``ceil(period / RK4_STEP)``.
    method : {"rk", "collocation"}
        CasADi's fixed-step explicit RK4 (``"rk"``, for the relaxed formulation) or implicit
        Radau collocation (``"collocation"``, for stiff models such as the seed's).

    Returns
    -------
    casadi.Function
        ``dynamic_step(x, u) -> x_next``: ``x`` and ``x_next`` of shape (nx,), ``u`` the track
        speeds (2N,) [m/s]; differentiable (forward and reverse).

    Raises
    ------
    ValueError
        A non-positive period or step count, an unknown method.
    """
    if not period > 0 or not math.isfinite(period):
        raise ValueError(f"dynamic_step: period must be a positive number of seconds, got "
                         f"{period!r}")
    if steps is None:
        steps = max(1, math.ceil(period / RK4_STEP - 1e-9))
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"dynamic_step: steps must be a positive integer, got {steps!r}")
    if method not in ("rk", "collocation"):
        raise ValueError(f"dynamic_step: method must be 'rk' or 'collocation', got {method!r}")
    x = ca.SX.sym("x", model.nx)
    u = ca.SX.sym("u", model.nu)
    dae = {"x": x, "p": u, "ode": model.dynamics()(x, u)}
    phi = ca.integrator("phi", method, dae, 0.0, period,
                        {"number_of_finite_elements": steps})
    xs, us = ca.MX.sym("x", model.nx), ca.MX.sym("u", model.nu)
    return ca.Function("dynamic_step", [xs, us], [phi(x0=xs, p=us)["xf"]], ["x", "u"],
                       ["x_next"])
