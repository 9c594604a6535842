"""Re-simulation of an OCP solution: how well the simulator reproduces the optimized motion.

The optimizer's trajectory satisfies its transcription of the model (and, with a smoother
optimizer model, a different model); :func:`replay` applies its track speeds to the simulator
and measures the position, heading and dolly errors against the solution.
"""

from __future__ import annotations

import numpy as np

from chs_ocp.mine.clearance import exact_clearances
from chs_ocp.mine.layout import MineLayout
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result
from chs_ocp.sim.simulate import simulate

__all__ = ["replay"]


def replay(result: Result, model: Model, dt: float = 0.05,
           layout: MineLayout | None = None) -> tuple[Result, dict]:
    """Re-simulate an OCP solution's track speeds and compare with its trajectory.

    The track speeds of the solution are piecewise linear in time (the control is their
    piecewise-constant rate); the simulator holds them on steps of ``dt``, sampled at the step
    midpoints.

    Parameters
    ----------
    result : Result
        An OCP solution (:func:`chs_ocp.ocp.solver.solve`).
    model : Model
        The simulated model: the optimizer's (transcription error) or the nominal one, when
        the optimizer used a smoother model (modelling error as well), also of another
        formulation (the plant states are compared; a relaxed model starts with its extra
        states at their fixed point).
    dt : float
        Simulation step [s].
    layout : MineLayout, optional
        Adds the exact clearance of the re-simulated train.

    Returns
    -------
    simulation : Result
        The re-simulation (CVODES).
    metrics : dict
        ``success``, ``message``, per MBC ``max_position_error_m`` (centre, over the solution
        grid) and ``final_position_error_m`` [m], ``max_heading_error_deg``, with pigs
        ``max_dolly_error_m``, and with a layout ``min_clearance_m`` [m].
    """
    t = np.asarray(result.t)
    steps = np.arange(0.0, t[-1] - 1e-9, dt) + 0.5 * dt
    speeds = np.column_stack([np.interp(steps, t, col) for col in np.asarray(result.u).T])
    x0 = np.asarray(result.x[0], dtype=float)
    if x0.size != model.nx:  # another formulation: the plant state, its extra states at rest
        x0 = model.extend(x0[: model.n_plant], np.asarray(result.u[0], dtype=float))
    sim = simulate(model, x0, speeds, float(t[-1]), dt=dt)
    upto = t[t <= sim.t[-1] + 1e-9]
    plant = model.n_plant
    states = np.column_stack([np.interp(upto, sim.t, col) for col in sim.x[:, :plant].T])
    ref = np.asarray(result.x)[: upto.size, :plant]
    pose = (states - ref).reshape(upto.size, model.n_mbc, 6)
    distance = np.hypot(pose[..., 0], pose[..., 1])
    metrics = {
        "success": bool(sim.success), "message": sim.message,
        "max_position_error_m": distance.max(axis=0).tolist(),
        "final_position_error_m": distance[-1].tolist(),
        "max_heading_error_deg": float(np.degrees(np.abs(pose[..., 2]).max())),
    }
    dollies = [name for name in sim.outputs if name.startswith("e_D_")]
    if dollies:
        metrics["max_dolly_error_m"] = float(max(
            np.max(np.abs(np.interp(upto, sim.t, sim.outputs[name])
                          - result.outputs[name][: upto.size])) for name in dollies))
    if layout is not None:
        metrics["min_clearance_m"] = float(np.min(exact_clearances(model, layout, sim.x)
                                                  ["min_clearance"]))
    return sim, metrics
