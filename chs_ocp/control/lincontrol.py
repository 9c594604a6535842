"""Classical path-following designs on the linear path-error model, run on the nonlinear plant.

Two controllers share the step protocol ``controller.step(t, x) -> u`` (also callable as
``u(t, x)``, the form :func:`chs_ocp.sim.simulate.simulate` takes). Both follow a *reference*:
the line or circle of their design trim, or any mine path (:class:`chs_ocp.mine.path.Path`),
with a curvature feed-forward and saturated track speeds
(:mod:`chs_ocp.control.pathcontrol`):

- :class:`LQRController` (:mod:`chs_ocp.control.lqr`): state feedback
  ``u = u_ff - K (z - z_ref)`` on the measured coordinates of :func:`feedback_model`
  (:mod:`chs_ocp.control.feedback`: per MBC ``e_y, e_psi, v_x, v_y, omega``; for a relaxed
  model the nominal linearization, with the track slips, lateral filter states and dolly
  bristle deflections; for a seed model the free-dolly linearization, with the dolly
  position ``e_D_i`` carried by MBC i >= 2), ``z_ref`` the steady motion at the reference
  curvature;
- :class:`PIDController` (:mod:`chs_ocp.control.pid`): per MBC a track-speed difference from
  the heading error and the lateral offset with integral action, gains from
  :func:`design_pid`.

This module runs and analyses them: :func:`closed_loop` runs a controller on the nonlinear
simulator from a perturbed trim; :func:`chs_ocp.control.pathfollow.follow_path` along a mine
path; both report :func:`chs_ocp.control.pathfollow.path_metrics`. :func:`loop_margins` gives
the loop-at-a-time gain and phase margins at the plant inputs.
"""

from __future__ import annotations

import math

import control
import numpy as np

from chs_ocp.control.feedback import (
    feedback_coordinates,
    feedback_model,
    free_dolly_model,
    nominal_design,
)
from chs_ocp.control.lqr import LQRController, LQRWeights, design_lqr
from chs_ocp.control.pathfollow import offset_state, run_closed_loop
from chs_ocp.control.pid import PIDController, PIDGains, design_pid, pid_transfer
from chs_ocp.control.trim import Trim
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result

__all__ = [
    "LQRController",
    "LQRWeights",
    "PIDController",
    "PIDGains",
    "closed_loop",
    "design_lqr",
    "design_pid",
    "feedback_coordinates",
    "feedback_model",
    "free_dolly_model",
    "loop_margins",
    "nominal_design",
    "pid_transfer",
]


def loop_margins(
    plant: control.StateSpace, controller: control.StateSpace, omega=None
) -> list[dict]:
    """Loop-at-a-time margins at every plant input (the other loops closed).

    Parameters
    ----------
    plant : control.StateSpace
        Strictly proper plant (D = 0) whose outputs the controller measures.
    controller : control.StateSpace
        ``K(s)`` with the negative-feedback convention ``u = -K(s) y``.
    omega : array_like, optional
        Frequency grid [rad/s] of the margin computation; default 1e-3 .. 1e4, 4000 points.

    Returns
    -------
    list of dict
        Per input: ``input``, ``gain_margin`` (factor; inf if none), ``phase_margin`` [deg],
        ``gain_crossover`` [rad/s], ``phase_crossover`` [rad/s], and
        ``closed_loop_max_real``: largest real part of the linear closed-loop poles (all
        loops closed) [1/s]; 0 for modes no loop acts on (e.g. the dolly spacings under PID).
    """
    if np.max(np.abs(plant.D)) > 0:
        raise ValueError("loop_margins needs a strictly proper plant (D = 0)")
    loop = control.series(plant, controller)  # plant input -> controller output
    a, b, c = (np.asarray(m) for m in (loop.A, loop.B, loop.C))
    max_real = float(np.max(np.linalg.eigvals(a - b @ c).real))
    grid = np.logspace(-3, 4, 4000) if omega is None else np.asarray(omega)
    out = []
    for j, name in enumerate(plant.input_labels):
        others = [k for k in range(b.shape[1]) if k != j]
        single = control.ss(a - b[:, others] @ c[others], b[:, [j]], c[[j]], 0)
        gm, pm, _, wpc, wgc, _ = control.stability_margins(control.frd(single, grid))
        out.append({"input": name, "gain_margin": float(gm), "phase_margin": float(pm),
                    "gain_crossover": float(wgc), "phase_crossover": float(wpc),
                    "closed_loop_max_real": max_real})
    return out


def closed_loop(
    model: Model,
    trim: Trim,
    controller,
    t_final: float,
    offset: float = 0.3,
    heading: float = math.radians(3.0),
    dt: float = 0.05,
    band: float = 0.03,
) -> Result:
    """Run a controller on the nonlinear model from a perturbed trim.

    Parameters
    ----------
    model : Model
        Plant (the nonlinear simulator integrates it with CVODES).
    trim : Trim
        Operating point and reference path.
    controller : callable
        ``u(t, x)`` (``controller.step``); a ``reset()`` method is called first if present.
    t_final : float
        Duration [s].
    offset : float
        Initial lateral offset of every MBC [m] (left positive).
    heading : float
        Initial heading error of every MBC [rad].
    dt : float
        Control period [s] (zero-order hold).
    band : float
        Settling band [m] of :func:`chs_ocp.control.pathfollow.path_metrics`.

    Returns
    -------
    Result
        :func:`chs_ocp.control.pathfollow.run_closed_loop` on the trim's line or circle.
    """
    x0 = offset_state(model, trim.path, trim.x, offset, heading)
    return run_closed_loop(model, trim.path, controller, x0, t_final, dt, band)
