"""Closed-loop path following on the nonlinear plant along any reference path, with metrics.

A reference is a :class:`chs_ocp.mine.path.Path` (a mine path: straights and clothoid-arc-clothoid
turns) or a :class:`chs_ocp.control.trim.ReferencePath` (the line or circle of a trim); both offer
``project(x, y, heading, s_guess, window)`` and ``point(s)``. :class:`PathTracker` projects
every MBC centre on it at every control step, continuing each MBC's progress from its
previous value (``s_guess``: an MBC stays on its own branch where the path passes close to
itself), and reports per MBC the progress, lateral offset (left positive), heading error and
the path curvature there, which the controllers of :mod:`chs_ocp.control.lincontrol` use for their
feedback and curvature feed-forward.

:func:`run_closed_loop` simulates a controller ``u(t, x)`` from a state and attaches
:func:`path_metrics`: what the NMPC reports (maximum and RMS lateral offset per MBC, minimum
clearance to the pillars, minimum dolly margin, maximum track speed), plus settling times.
:func:`follow_path` starts it from the train laid along a mine path
(:func:`chs_ocp.mine.path.place_train`), optionally offset from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from chs_ocp.control.trim import ReferencePath
from chs_ocp.mine.clearance import clearance_metrics
from chs_ocp.mine.layout import MineLayout
from chs_ocp.mine.path import Path, place_train
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result
from chs_ocp.sim.simulate import SimOptions, simulate

__all__ = [
    "PathErrors",
    "PathTracker",
    "Reference",
    "follow_path",
    "offset_state",
    "path_metrics",
    "run_closed_loop",
    "track",
]

Reference = Path | ReferencePath
"""A mine path or the line/circle of a trim."""


class PathErrors(NamedTuple):
    """Path coordinates of the MBC centres (arrays (N,), or (n, N) over a trajectory).

    Attributes
    ----------
    s : numpy.ndarray
        Progress of the nearest path point [m].
    lateral : numpy.ndarray
        Lateral offset, left positive [m].
    heading_err : numpy.ndarray
        Heading minus path heading, wrapped to ``(-pi, pi]`` [rad].
    curvature : numpy.ndarray
        Path curvature at ``s`` [1/m].
    """

    s: np.ndarray
    lateral: np.ndarray
    heading_err: np.ndarray
    curvature: np.ndarray


@dataclass
class PathTracker:
    """Per-MBC projection on a reference, progress continued from the previous call.

    Attributes
    ----------
    model : Model
        The train (its N).
    path : Path or ReferencePath
        The reference.
    window : float
        Search half-width around the previous progress [m] (a mine path's
        :meth:`chs_ocp.mine.path.Path.project`); an MBC moves far less than this per control
        period.
    """

    model: Model
    path: Reference
    window: float = 5.0
    _s: np.ndarray | None = field(init=False, repr=False, default=None)

    def reset(self) -> None:
        """Forget the progress: the next call projects globally."""
        self._s = None

    def errors(self, x) -> PathErrors:
        """Path coordinates of every MBC centre of the state ``x`` (6N,)."""
        pose = np.asarray(x, dtype=float)[: self.model.n_plant].reshape(-1, 6)[:, :3]
        proj = self.path.project(pose[:, 0], pose[:, 1], pose[:, 2], s_guess=self._s,
                                 window=self.window)
        self._s = np.asarray(proj.s, dtype=float)
        return PathErrors(self._s, np.asarray(proj.lateral, dtype=float),
                          np.asarray(proj.heading_err, dtype=float), self.path.point(self._s)[3])


def track(model: Model, path: Reference, states) -> PathErrors:
    """:class:`PathErrors` of a trajectory (n, 6N), sample by sample with continuation."""
    tracker = PathTracker(model, path)
    rows = [tracker.errors(x) for x in np.atleast_2d(np.asarray(states, dtype=float))]
    return PathErrors(*(np.array(v) for v in zip(*rows, strict=True)))


def offset_state(model: Model, path: Reference, x, offset: float = 0.0,
                 heading: float = 0.0) -> np.ndarray:
    """A state with every MBC moved left of the path and turned (body velocities kept).

    Parameters
    ----------
    model : Model
        The model.
    path : Path or ReferencePath
        The reference.
    x : array_like, shape (6N,)
        The unperturbed state (e.g. a trim or :func:`chs_ocp.mine.path.place_train`).
    offset : float
        Added lateral offset [m] (left positive).
    heading : float
        Added heading error [rad].

    Returns
    -------
    numpy.ndarray, shape (6N,)
    """
    state = np.array(x, dtype=float)
    e = PathTracker(model, path).errors(state)
    px, py, psi, _ = path.point(e.s)
    lateral = e.lateral + offset
    pose = state[: model.n_plant].reshape(model.n_mbc, 6)  # a view: extra states unchanged
    pose[:, 0] = px - lateral * np.sin(psi)
    pose[:, 1] = py + lateral * np.cos(psi)
    pose[:, 2] = psi + e.heading_err + heading
    return state


def path_metrics(result: Result, model: Model, path: Reference, band: float = 0.03,
                 layout: MineLayout | None = None, errors: PathErrors | None = None) -> dict:
    """Path-following metrics of a run (those the NMPC reports, and settling).

    Parameters
    ----------
    result : Result
        A simulation of ``model``.
    model : Model
        Its model.
    path : Path or ReferencePath
        The reference.
    band : float
        Settling band of the lateral offset [m].
    layout : MineLayout, optional
        The mine: adds ``min_clearance_m`` and ``min_clearance_per_body_m``
        (:func:`chs_ocp.mine.clearance.clearance_metrics`, exact signed clearances; negative:
        penetrating).
    errors : PathErrors, optional
        ``track(model, path, result.x)`` if already computed.

    Returns
    -------
    dict
        Lists per MBC: ``max_lateral_offset_m``, ``rms_lateral_offset_m``,
        ``final_lateral_offset_m``, ``max_heading_error_deg``, ``settling_time_s`` (after
        which ``|e_y| <= band`` to the end; None if never); scalars ``settling_band_m``,
        ``min_dolly_margin_m`` (smallest distance of a dolly to a travel limit; None for one
        MBC), ``max_track_speed_m_s``, ``success``.
    """
    e = track(model, path, result.x) if errors is None else errors
    settle = []
    for col in e.lateral.T:
        outside = np.nonzero(np.abs(col) > band)[0]
        if outside.size == 0:
            settle.append(0.0)
        elif outside[-1] == col.size - 1:
            settle.append(None)
        else:
            settle.append(float(result.t[outside[-1] + 1]))
    dolly = model.params.dolly
    margins = [np.minimum(result.outputs[f"e_D_{k}"] - dolly.travel_min,
                          dolly.travel_max - result.outputs[f"e_D_{k}"])
               for k in range(2, model.n_mbc + 1)]
    metrics = {
        "max_lateral_offset_m": np.max(np.abs(e.lateral), axis=0).tolist(),
        "rms_lateral_offset_m": np.sqrt(np.mean(e.lateral**2, axis=0)).tolist(),
        "final_lateral_offset_m": e.lateral[-1].tolist(),
        "max_heading_error_deg": np.degrees(np.max(np.abs(e.heading_err), axis=0)).tolist(),
        "settling_time_s": settle,
        "settling_band_m": band,
        "min_dolly_margin_m": float(np.min(margins)) if margins else None,
        "max_track_speed_m_s": float(np.max(np.abs(result.u))),
        "success": bool(result.success),
    }
    if layout is not None:
        metrics.update(clearance_metrics(result, model, layout))
    return metrics


def run_closed_loop(
    model: Model,
    path: Reference,
    controller,
    x0,
    t_final: float,
    dt: float = 0.05,
    band: float = 0.03,
    layout: MineLayout | None = None,
    progress=None,
) -> Result:
    """Simulate a path-following controller on the nonlinear model.

    Parameters
    ----------
    model : Model
        Plant (CVODES, reltol 1e-6, abstol 1e-8).
    path : Path or ReferencePath
        The reference of the metrics.
    controller : callable
        ``u(t, x)``; its ``reset()`` (if any) is called first.
    x0 : array_like, shape (6N,)
        Initial state.
    t_final : float
        Duration [s].
    dt : float
        Control period [s] (zero-order hold).
    band : float
        Settling band [m] of :func:`path_metrics`.
    layout : MineLayout, optional
        Mine of the clearance metrics.
    progress : callable, optional
        ``progress(step, t, t_final)`` of :func:`chs_ocp.sim.simulate.simulate`.

    Returns
    -------
    Result
        With ``s_i`` (progress along the path [m]), ``ey_i`` and ``epsi_i`` added to its
        outputs and :func:`path_metrics` as its ``metrics``.
    """
    if hasattr(controller, "reset"):
        controller.reset()
    res = simulate(model, x0, controller, t_final, dt=dt,
                   options=SimOptions(reltol=1e-6, abstol=1e-8), progress=progress)
    e = track(model, path, res.x)
    for i in range(model.n_mbc):
        res.outputs[f"s_{i + 1}"] = e.s[:, i]
        res.outputs[f"ey_{i + 1}"] = e.lateral[:, i]
        res.outputs[f"epsi_{i + 1}"] = e.heading_err[:, i]
    res.metrics = path_metrics(res, model, path, band, layout, errors=e)
    return res


def follow_path(
    model: Model,
    path: Path,
    controller,
    t_final: float,
    s_head: float,
    speed: float,
    offset: float = 0.0,
    heading: float = 0.0,
    layout: MineLayout | None = None,
    dt: float = 0.05,
    band: float = 0.03,
) -> Result:
    """Run a controller along a mine path from the train laid on it.

    Parameters
    ----------
    model : Model
        The train.
    path : Path
        The mine path.
    controller : callable
        ``u(t, x)`` following ``path`` (e.g. :class:`chs_ocp.control.lincontrol.LQRController`
        with ``reference=path``).
    t_final : float
        Duration [s].
    s_head : float
        Initial progress of MBC 1 [m] (:func:`chs_ocp.mine.path.place_train`).
    speed : float
        Initial forward speed of every MBC [m/s].
    offset, heading : float
        Initial lateral offset [m] and heading error [rad] of every MBC
        (:func:`offset_state`).
    layout : MineLayout, optional
        Mine of the clearance metrics.
    dt, band : float
        As :func:`run_closed_loop`.

    Returns
    -------
    Result
        As :func:`run_closed_loop`.
    """
    x0 = offset_state(model, path, place_train(model, path, s_head, speed), offset, heading)
    return run_closed_loop(model, path, controller, x0, t_final, dt, band, layout)

