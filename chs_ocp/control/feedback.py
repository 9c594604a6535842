"""The design model of the linear path-following controllers, in the coordinates they measure.

Nominal design (relaxed models, the default for them). The relaxed formulation
(:mod:`chs_ocp.physics.relaxed`) linearizes well: a sticking dolly is its mount's spring
(``rail_stiffness`` sigma0, ``rail_damping``), the track slips and lateral filters are fast
stable states. :func:`feedback_model` linearizes the model itself. About a trim (``z = 0``,
``v_D = 0``) the bristle rate is ``dz/dt = v_D = de_D/dt``, so ``z_k - e_D_k`` is invariant:
the linear model has the rest position of the mount, ``e_D - z``, as an uncontrollable
integrator (the dolly moves only by sliding, which the linear model does not have). The
design model is restricted to the invariant subspace ``delta e_D = delta z`` (exact): the
dolly coordinate is the deflection ``z_k``, measured as the elastic force ``sigma0 z_k`` of the
mount (a load pin), and weighting it against the sliding deflection ``F_c / sigma0`` keeps the
dolly friction below its capacity (:func:`sliding_deflections`): the controller does not push
the MBCs through the pigs, and a dolly that does not slide stays inside its travel.

Free-dolly design (seed models, the default for them). The seed's smoothed dolly friction
``mu (|N| + W) sign_eps(v_D)`` is, linearized at the trim's ``v_D = 0``, a viscous damper of
slope ``mu (|N| + W) / eps_D`` (about 3e7 N s/m with ``smoothing.dolly_velocity`` = 1e-4
m/s): the linear train has its dollies locked, and an LQR designed on it pushes and pulls the
MBCs through the pigs (it commands MBC 3 ahead at 1 m/s against MBC 2 in a 25 m turn). On the
nonlinear plant the dollies slide as soon as that force passes their Coulomb capacity
``mu (|N| + W)`` (about 3 kN), and a dolly runs into its travel limit within two seconds.
:func:`free_dolly_model` therefore removes the dolly friction (the seed's formulation with
``dolly.friction`` and ``dolly.end_zone_friction`` = 0; the trim is the same, a dolly at rest
carries no friction) and the design weights the dolly positions ``e_D_k``: it regulates the
spacing with the tracks and treats the friction as a disturbance. It neglects a relaxed
plant's contact compliances (its extra states are not measured).

The measured coordinates (:func:`feedback_coordinates`) are per MBC ``e_y, e_psi, v_x, v_y,
omega``; free dollies: the dolly position ``e_D_k`` carried by MBC k >= 2; nominal relaxed:
the track slips ``s_R_i, s_L_i`` (track speed against ground speed), the lateral filter states
``vyf_i, wf_i`` (a first-order filter of the measured ``v_y, omega``) and the bristle
deflections ``z_k``, read from the simulator's state.
"""

from __future__ import annotations

import dataclasses

import control
import numpy as np

from chs_ocp.config.params import GRAVITY
from chs_ocp.control.linearize import path_error_model
from chs_ocp.control.pathfollow import PathErrors
from chs_ocp.control.trim import Trim
from chs_ocp.physics.model import Model

__all__ = [
    "feedback_coordinates",
    "feedback_model",
    "free_dolly_model",
    "nominal_design",
    "sliding_deflections",
]


def nominal_design(model: Model, free_dollies: bool | None = None) -> bool:
    """Whether a design linearizes the model itself (True) or :func:`free_dolly_model`.

    ``free_dollies`` None: nominal for a relaxed model, free dollies for the seed's
    formulation (whose linearization locks the dollies, see the module docstring).
    """
    return model.relaxed if free_dollies is None else not free_dollies


def free_dolly_model(model: Model) -> Model:
    """The seed-formulation model with frictionless dollies (``dolly.friction =
    dolly.end_zone_friction = 0``): the free-dolly design model (module docstring)."""
    seed = model.seed()
    dolly = dataclasses.replace(seed.params.dolly, friction=0.0, end_zone_friction=0.0)
    return dataclasses.replace(seed, params=dataclasses.replace(seed.params, dolly=dolly))


def sliding_deflections(model: Model, trim: Trim) -> np.ndarray:
    """Sliding deflections ``z_ss = mu(e_D) (|N| + (m_D + m_P / 2) g) / sigma0`` at a trim:
    the dolly capacities over the rail stiffness (:func:`chs_ocp.physics.relaxed.bristle`).

    Returns
    -------
    numpy.ndarray, shape (N - 1,)
        Per dolly k = 2..N [m] (the bristle deflection at which it slides).
    """
    out = model.outputs()(x=trim.x, u=trim.u)
    params = model.params
    weight = (params.dolly.mass + 0.5 * params.pig.mass) * GRAVITY
    return np.array([float(out[f"mu_D_{k}"]) * (abs(float(out[f"N_{k}"])) + weight)
                     for k in range(2, model.n_mbc + 1)]) / params.formulation.rail_stiffness


def feedback_coordinates(model: Model, names, x, errors: PathErrors) -> np.ndarray:
    """The feedback coordinates ``names`` of a state with its path errors.

    Parameters
    ----------
    model : Model
        Plant model.
    names : sequence of str
        Coordinates (the state labels of :func:`feedback_model`): ``ey_i``, ``epsi_i``
        (path errors), ``e_D_k`` (dolly positions) and state names (``vx_i``, ``s_R_i``,
        ``z_k``, ...).
    x : array_like, shape (nx,)
        State.
    errors : PathErrors
        Path errors of ``x``.

    Returns
    -------
    numpy.ndarray, shape (len(names),)
        In the units of the state and path errors (m, rad, m/s, rad/s; slips -).
    """
    full = np.asarray(x, dtype=float).ravel()
    if full.size != model.nx:  # a plant of another formulation
        if model.relaxed:
            raise ValueError(f"feedback_coordinates: a design on the relaxed formulation feeds "
                             f"back its contact states; the state has {full.size} entries, "
                             f"the design model {model.nx}")
        full = full[: model.n_plant]  # a seed design on a relaxed plant: its plant states
    values = dict(zip(model.state_names, full, strict=True))
    for i in range(model.n_mbc):
        values[f"ey_{i + 1}"] = errors.lateral[i]
        values[f"epsi_{i + 1}"] = errors.heading_err[i]
    if any(name.startswith("e_D_") for name in names):
        e_d = np.asarray(model.functions().reach(full)[1], dtype=float).ravel()
        values.update({f"e_D_{k + 2}": v for k, v in enumerate(e_d)})
    return np.array([values[name] for name in names])


def feedback_model(model: Model, trim: Trim, free_dollies: bool | None = None
                   ) -> control.StateSpace:
    """Linear model about a trim in the coordinates the controllers measure.

    The path-error model (:func:`chs_ocp.control.linearize.path_error_model`) without the
    along-track position ``s_1`` (a pure output about a trim: its column of A vanishes), with
    every arc spacing ``ds_k`` replaced by the dolly position ``e_D_k`` on MBC k (a change of
    coordinates ``z' = T z``, ``T`` the exact Jacobian of ``e_D`` in path coordinates; on a
    circle ``e_D`` also depends on the lateral and heading errors). Nominal relaxed design:
    then restricted to ``delta e_D_k = delta z_k`` (the module docstring), which removes
    ``e_D_k``.

    Parameters
    ----------
    model : Model
        Plant model.
    trim : Trim
        Operating point.
    free_dollies : bool, optional
        Linearize :func:`free_dolly_model` (True) or ``model`` itself (False); default
        :func:`nominal_design`: nominal for a relaxed model, free dollies for a seed one.

    Returns
    -------
    control.StateSpace
        All states are outputs; inputs the track speeds. States: free dollies ``ey_1,
        epsi_1, vx_1, vy_1, omega_1, e_D_2, ey_2, ...`` (6N - 1); nominal, seed model: the
        same; nominal, relaxed model: ``ey_1, ..., omega_N``, then the extra states
        (``s_R_1, ..., wf_N, z_2, ...``; nx - N).

    Raises
    ------
    ValueError
        If ``s_1`` enters the dynamics (not a trim), or (relaxed) ``z - e_D`` is not invariant
        (the structure the restriction relies on).
    """
    nominal = nominal_design(model, free_dollies)
    design = model if nominal else free_dolly_model(model)
    n, nx = model.n_mbc, design.nx
    dollies = [f"e_D_{k}" for k in range(2, n + 1)]
    at = dataclasses.replace(trim, x=np.asarray(trim.x)[:nx])  # free dollies: plant states
    sys = path_error_model(design, at, outputs=dollies)
    a = np.asarray(sys.A)
    if np.max(np.abs(a[:, 0])) > 1e-9 * max(1.0, np.max(np.abs(a))):
        raise ValueError("s_1 enters the dynamics: not a path-error model about a trim")
    spacing = [6 * k for k in range(1, n)]  # rows of ds_k, then of e_D_k
    t = np.eye(nx)
    t[spacing] = np.asarray(sys.C)
    a, b = t @ a @ np.linalg.inv(t), t @ np.asarray(sys.B)
    labels = list(sys.state_labels)
    for row, name in zip(spacing, dollies, strict=True):
        labels[row] = name
    keep = [k for k in range(1, nx) if not (design.relaxed and k in spacing)]
    v = np.eye(nx)[:, keep]  # reduced coordinates -> all but s_1
    if design.relaxed and spacing:  # delta e_D_k = delta z_k: e_D_k moves with z_k
        bristles = [labels.index(f"z_{k}") for k in range(2, n + 1)]
        v[spacing] = v[bristles]
        if np.max(np.abs((a[spacing] - a[bristles]) @ v)) > 1e-9 * np.max(np.abs(a)):
            raise ValueError("z - e_D is not invariant: a dolly slides at the trim")
    states = [labels[k] for k in keep]
    return control.ss(a[keep] @ v, b[keep], np.eye(len(states)),
                      np.zeros((len(states), model.nu)), states=states,
                      inputs=sys.input_labels, outputs=states, name=f"{sys.name}_feedback")
