"""Which limits held the train back in a closed-loop run, and for how long.

A controller that rides a track at its speed limit, or a floor that cannot give the thrust a
turn needs, shows in the plant's signals, not in the solver's status. :func:`active_limits`
measures, on the simulated plant (its own floor, which the controller may not know), the time
each limit was active:

- ``track_speed``: some ``|V_t|`` within 1 mm/s of ``track_speed_max``;
- ``track_rate``: some track speed changing by the full ``track_accel_max T_s`` in a period;
- ``traction``: some track developing at least ``traction_limit`` of the floor's maximum
  thrust (:func:`chs_ocp.mpc.prediction.traction_usage` of its slip, with the plant's shear
  modulus);
- ``pin``: some pin force above ``pin_force_max`` (when a rating is given);
- ``dolly_end_zone``: some dolly inside an end zone of its travel.

Each entry gives the time [s], its fraction of the run and the signal most often at its
limit (e.g. ``VtR_1``).
"""

from __future__ import annotations

import numpy as np

from chs_ocp.mpc.options import MPCOptions
from chs_ocp.mpc.prediction import traction_usage
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result

__all__ = ["SPEED_TOLERANCE", "active_limits"]

SPEED_TOLERANCE = 1e-3
"""A track speed this close to its limit counts as at the limit [m/s]."""


def _entry(active: np.ndarray, names: list[str], dt: np.ndarray) -> dict:
    """Time at a limit of a (n, signals) boolean array."""
    if active.size == 0:
        return {"time_s": 0.0, "fraction": 0.0, "signal": ""}
    any_active = active.any(axis=1)
    total = float(np.sum(dt))
    time = float(np.sum(dt[any_active]))
    counts = (active * dt[:, None]).sum(axis=0)
    return {"time_s": time, "fraction": time / total if total > 0 else 0.0,
            "signal": names[int(np.argmax(counts))] if time > 0 else ""}


def active_limits(plant: Model, result: Result, options: MPCOptions) -> dict[str, dict]:
    """Time each limit was active in a closed-loop run (module docstring).

    Parameters
    ----------
    plant : Model
        The simulated plant (its floor decides the traction).
    result : Result
        The run: ``t`` (n,), ``u`` (n-1 or n, 2N) and the plant's named outputs.
    options : MPCOptions
        The controller's limits.

    Returns
    -------
    dict
        ``{limit: {"time_s", "fraction", "signal"}}`` for every limit of the module
        docstring (``pin`` only with a rating).
    """
    t = np.asarray(result.t, dtype=float)
    u = np.asarray(result.u, dtype=float)
    n_u = min(len(u), len(t) - 1)
    dt = np.diff(t)[:n_u]
    u = u[:n_u]
    out = result.outputs
    n = plant.n_mbc
    inputs = list(plant.input_names)
    limits = {"track_speed": _entry(np.abs(u) >= options.track_speed_max - SPEED_TOLERANCE,
                                    inputs, dt)}
    step = options.track_accel_max * options.period
    change = np.abs(np.diff(np.vstack([u[:1], u]), axis=0))
    limits["track_rate"] = _entry(change >= step * (1.0 - 1e-6), inputs, dt)
    terrain, length = plant.params.terrain, plant.params.mbcs[0].track_length
    slips = [f"slip_{side}_{i + 1}" for i in range(n) for side in "RL"]
    values = np.column_stack([
        traction_usage(np.maximum(np.abs(out[k][:n_u]), 1e-12), terrain.shear_modulus, length)
        for k in slips])
    limits["traction"] = _entry(values >= options.traction_limit, slips, dt)
    pins = [f"F_PM_{j + 1}" for j in range(plant.params.n_pig)]
    if options.pin_force_max is not None and pins:
        force = np.column_stack([np.hypot(out[f"F_PM_x_{j + 1}"][:n_u],
                                          out[f"F_PM_y_{j + 1}"][:n_u])
                                 for j in range(plant.params.n_pig)])
        limits["pin"] = _entry(force > options.pin_force_max, pins, dt)
    dolly = plant.params.dolly
    dollies = [k for k in out if k.startswith("e_D_")]
    if dollies:
        e_d = np.column_stack([np.asarray(out[k][:n_u]) for k in dollies])
        inside = ((e_d < dolly.travel_min + dolly.end_zone_width)
                  | (e_d > dolly.travel_max - dolly.end_zone_width))
        limits["dolly_end_zone"] = _entry(inside, dollies, dt)
    return limits
