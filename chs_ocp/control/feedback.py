"""The design model of the linear path-following controllers, in the coordinates they measure.

Design model: free dollies. The smoothed dolly friction ``mu (|N| + W) sign_eps(v_D)`` is,
linearized at the trim's ``v_D = 0``, a viscous damper of slope ``mu (|N| + W) / eps_D``
(about 3e7 N s/m with ``smoothing.dolly_velocity`` = 1e-4 m/s): the linear train has its
dollies locked, and an LQR designed on it pushes and pulls the MBCs through the pigs (it
commands MBC 3 ahead at 1 m/s against MBC 2 in a 25 m turn). On the nonlinear plant the
dollies slide as soon as that force passes their Coulomb capacity ``mu (|N| + W)`` (about
3 kN), and a dolly runs into its travel limit within two seconds. :func:`feedback_model`
therefore linearizes the model with the dolly friction removed (:func:`free_dolly_model`:
``dolly.friction`` and ``dolly.end_zone_friction`` = 0; the trim is the same, a dolly at rest
carries no friction) and weights the dolly positions: the design regulates the spacing with
the tracks, which the plant can do, and treats the friction as a disturbance.

The measured coordinates (:func:`feedback_names`) are per MBC ``e_y, e_psi, v_x, v_y,
omega``, and the dolly position ``e_D_i`` carried by MBC i >= 2.
"""

from __future__ import annotations

import dataclasses

import control
import numpy as np

from chs_ocp.control.linearize import path_error_model
from chs_ocp.control.trim import Trim
from chs_ocp.physics.model import Model

__all__ = ["feedback_model", "feedback_names", "free_dolly_model"]


def free_dolly_model(model: Model) -> Model:
    """The model with frictionless dollies (``dolly.friction = dolly.end_zone_friction = 0``).

    The design model of :func:`feedback_model` (see the module docstring).
    """
    params = model.params
    dolly = dataclasses.replace(params.dolly, friction=0.0, end_zone_friction=0.0)
    return dataclasses.replace(model, params=dataclasses.replace(params, dolly=dolly))


def feedback_names(n_mbc: int) -> list[str]:
    """Feedback coordinates ``ey_1, epsi_1, vx_1, vy_1, omega_1, e_D_2, ey_2, ...``."""
    return [name for i in range(1, n_mbc + 1)
            for name in ([f"e_D_{i}"] if i > 1 else []) + [
                f"{k}_{i}" for k in ("ey", "epsi", "vx", "vy", "omega")]]


def feedback_model(model: Model, trim: Trim, free_dollies: bool = True) -> control.StateSpace:
    """Linear model about a trim in the coordinates the controllers measure.

    The path-error model (:func:`chs_ocp.control.linearize.path_error_model`) without the
    along-track position ``s_1`` (a pure output about a trim: its column of A vanishes), with
    every arc spacing ``ds_i`` replaced by the dolly position ``e_D_i`` on MBC i (a change of
    coordinates ``z' = T z``, ``T`` the exact Jacobian of ``e_D`` in path coordinates; on a
    circle ``e_D`` also depends on the lateral and heading errors).

    Parameters
    ----------
    model : Model
        Plant model.
    trim : Trim
        Operating point.
    free_dollies : bool
        Linearize :func:`free_dolly_model` (default; see the module docstring) instead of
        ``model`` itself.

    Returns
    -------
    control.StateSpace
        States :func:`feedback_names` (6N - 1), all of them outputs; inputs the track speeds.

    Raises
    ------
    ValueError
        If ``s_1`` enters the dynamics (not a trim).
    """
    design = free_dolly_model(model) if free_dollies else model
    n = model.n_mbc
    dollies = [f"e_D_{i}" for i in range(2, n + 1)]
    sys = path_error_model(design, trim, outputs=dollies)
    a = np.asarray(sys.A)
    if np.max(np.abs(a[:, 0])) > 1e-9 * max(1.0, np.max(np.abs(a))):
        raise ValueError("s_1 enters the dynamics: not a path-error model about a trim")
    t = np.eye(model.nx)
    for k in range(n - 1):
        t[6 * (k + 1)] = np.asarray(sys.C)[k]
    t = t[1:, 1:]
    a_new = t @ a[1:, 1:] @ np.linalg.inv(t)
    names = feedback_names(n)
    return control.ss(a_new, t @ np.asarray(sys.B)[1:], np.eye(len(names)),
                      np.zeros((len(names), model.nu)), states=names, inputs=sys.input_labels,
                      outputs=names, name=f"{sys.name}_feedback")
