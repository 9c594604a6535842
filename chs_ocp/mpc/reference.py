"""What the NMPC tracks over its horizon: the mine path, or a planned maneuver of every MBC.

A reference is called once per control period with the measured MBC poses and returns a
:class:`Horizon`: reference poses at the K+1 nodes, feed-forward track speeds for the K
periods and reference dolly positions at the nodes.

- :class:`PathReference` (every MBC along the mine path's centreline): reference points
  advancing at the scenario speed from each MBC's own progress, stopping at the end of the
  route; feed-forward track speeds of the path curvature through the identified kinematics;
  the dollies at mid-travel. What wide openings allow.
- :class:`PlanReference` (a planned maneuver, :class:`PlannedMotion`): the poses, track
  speeds and dolly positions of the plan, per MBC, at the plan's time ``tau + k T_s``. The
  phase ``tau`` is the plan time whose poses are nearest the measured ones (least sum of
  squared centre distances over the MBCs, searched forward from the last phase: it never runs
  back), so that a train held back by the floor resumes the plan where it is instead of
  chasing a reference that has run ahead. After the plan's end the reference holds its final
  poses with the tracks at rest. What narrow openings need: in a 20 ft intersection the MBCs
  must leave the centreline by metres (:mod:`chs_ocp.runs.plan`). A train that strays farther
  than ``deviation_max`` from the plan, the motion checked clear of the pillars, is brought
  back to the planned poses where the plan stopped, and held there
  (:meth:`PlanReference.halt`, :meth:`PlanReference.hold`).

  A minimum-time plan runs its tracks at their limits, which leaves the feedback nothing to
  correct with; the reference can run the plan slower (``rate`` < 1: plan time advances
  ``rate`` seconds per second, the feed-forward track speeds scaled alike). On a floor whose
  resistance does not depend on speed (Coulomb friction and shear, the seed's model) the
  slowed motion is the same path with the same slips, at quasi-static speeds.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from chs_ocp.control.pathfollow import PathTracker
from chs_ocp.mine.path import Path
from chs_ocp.mpc.kinematic_model import KinematicParams, geometry_function
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result

__all__ = ["Horizon", "PathReference", "PlanReference", "PlannedMotion", "Reference",
           "planned_motion"]


STRAIGHT_TOLERANCE_DEG = 1.0
"""Largest heading difference between the MBCs (and from their direction of travel) for a
plan to count as starting straight, so that it can be extended backwards (a lead-in) [deg]."""


@dataclass(frozen=True)
class Horizon:
    """A reference over the horizon.

    Attributes
    ----------
    poses : numpy.ndarray, shape (K+1, N, 3)
        Reference ``X, Y, theta`` of every MBC at the nodes [m, m, rad].
    tracks : numpy.ndarray, shape (K, 2N)
        Feed-forward track speeds ``VtR_i, VtL_i`` per period [m/s].
    dollies : numpy.ndarray, shape (K+1, P)
        Reference dolly positions at the nodes [m].
    """

    poses: np.ndarray
    tracks: np.ndarray
    dollies: np.ndarray


def _unwrap_to(heading: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Reference headings (K+1, N) moved by whole turns next to the measured ``theta`` (N,)."""
    return heading + 2.0 * np.pi * np.round((theta - heading[0]) / (2.0 * np.pi))


class PathReference:
    """Every MBC along the mine path (module docstring).

    Parameters
    ----------
    model : Model
        The train (its N and dolly travel).
    path : Path
        The mine path.
    kinematics : KinematicParams
        The identified kinematics (feed-forward track speeds and the steady sideslip).
    period : float
        Control period [s].
    horizon : int
        Nodes after the first ``K``.
    speed : float
        Reference speed along the path [m/s].
    track_speed_max : float
        Feed-forward track speeds are clipped to this [m/s].
    stop_progress : sequence of float, optional
        Progress at which each MBC stops [m] (default: MBC 1 at the end of the path, the
        others at their initial distance behind it, set by the first call).
    """

    def __init__(self, model: Model, path: Path, kinematics: KinematicParams, period: float,
                 horizon: int, speed: float, track_speed_max: float,
                 stop_progress: Sequence[float] | None = None) -> None:
        self.model, self.path, self.kinematics = model, path, kinematics
        self.period, self.horizon, self.speed = period, int(horizon), speed
        self.track_speed_max = track_speed_max
        dolly = model.params.dolly
        self._mid = 0.5 * (dolly.travel_min + dolly.travel_max)
        self._stop = None if stop_progress is None else np.asarray(stop_progress, float)
        self.reset()

    def reset(self) -> None:
        """Forget the progress (a new run)."""
        self._tracker = PathTracker(self.model, self.path)
        self.stop_progress = self._stop
        self.progress: np.ndarray | None = None
        self._route_stop: np.ndarray | None = None

    def coordinate(self) -> float | None:
        """Where MBC 1 is: its progress at the last call [m] (None before the first)."""
        return None if self.progress is None else float(self.progress[0])

    def curvature_profile(self, step: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MBC 1's reference ahead as ``(coordinate, arc, curvature)`` on a grid of ``step``
        [m]: progress [m], the same as arc length [m], the path's curvature [1/m]."""
        s = np.linspace(0.0, self.path.length, max(2, int(self.path.length / step) + 1))
        return s, s, np.asarray(self.path.point(s)[3], dtype=float)

    def stop_at(self, coordinate: float) -> None:
        """Bring the train to rest with MBC 1 at progress ``coordinate`` [m] (the others at
        their distances behind it), if that is before where it stops now."""
        if self.stop_progress is not None and coordinate < self.stop_progress[0]:
            if self._route_stop is None:
                self._route_stop = self.stop_progress
            self.stop_progress = self.stop_progress - (self.stop_progress[0] - coordinate)

    def resume(self) -> None:
        """Undo :meth:`stop_at`: the route's own stop points again."""
        if self._route_stop is not None:
            self.stop_progress, self._route_stop = self._route_stop, None

    def halt(self, q: np.ndarray) -> str:
        """Why the train must stop now (the path reference never stops it): ``""``."""
        del q
        return ""

    def __call__(self, q: np.ndarray) -> Horizon:
        """The reference for the measured poses ``q`` (3N,).

        The reference heading is the path's minus the steady sideslip of the kinematics
        (:meth:`KinematicParams.sideslip`), so that following it keeps the centre on the
        path.
        """
        n = self.model.n_mbc
        s0 = self._tracker.errors(np.column_stack([q.reshape(n, 3), np.zeros((n, 3))])
                                  .ravel()).s
        if self.stop_progress is None:
            self.stop_progress = self.path.length - (s0[0] - s0)
        self.progress = s0
        steps = np.arange(self.horizon + 1)[:, None] * self.period * self.speed
        s = np.maximum(np.minimum(s0[None, :] + steps, self.stop_progress[None, :]),
                       s0[None, :])
        x, y, psi, kappa = self.path.point(s)
        psi = _unwrap_to(psi, q.reshape(n, 3)[:, 2])
        speed = np.diff(s, axis=0) / self.period
        u_ff = self.kinematics.track_speeds(speed, kappa[:-1])
        heading = psi - self.kinematics.sideslip(kappa)
        dollies = np.full((self.horizon + 1, self.model.params.n_pig), self._mid)
        return Horizon(np.stack([x, y, heading], axis=-1),
                       np.clip(u_ff, -self.track_speed_max, self.track_speed_max), dollies)


@dataclass(frozen=True)
class PlannedMotion:
    """A planned motion of the train: what :class:`PlanReference` tracks.

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Plan time, increasing, from 0 [s].
    poses : numpy.ndarray, shape (n, N, 3)
        ``X, Y, theta`` of every MBC [m, m, rad] (headings continuous).
    tracks : numpy.ndarray, shape (n, 2N)
        Track speeds ``VtR_i, VtL_i`` held from each sample to the next [m/s].
    dollies : numpy.ndarray, shape (n, P)
        Dolly positions [m].
    lead_in_s : float
        Duration of the straight run prepended to the plan (:meth:`with_lead_in`) [s].
    """

    t: np.ndarray
    poses: np.ndarray
    tracks: np.ndarray
    dollies: np.ndarray
    lead_in_s: float = 0.0

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        for name in ("poses", "tracks", "dollies"):
            if getattr(self, name).shape[0] != n:
                raise ValueError(f"PlannedMotion.{name} must have {n} samples (as t), got "
                                 f"shape {getattr(self, name).shape}")
        if n < 2 or not np.all(np.diff(self.t) > 0.0):
            raise ValueError("PlannedMotion.t must hold at least two increasing times")

    @property
    def duration(self) -> float:
        """Plan time of the last sample [s]."""
        return float(self.t[-1])

    def at(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Poses (m, N, 3) and dolly positions (m, P) interpolated at the plan times ``tau``
        (m,), held at the ends, and the track speeds (m, 2N) held on each sample step (zero
        after the end: the train at rest)."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        flat = self.poses.reshape(len(self.t), -1)
        poses = np.column_stack([np.interp(tau, self.t, col) for col in flat.T])
        dollies = np.column_stack([np.interp(tau, self.t, col) for col in self.dollies.T]
                                  or [np.zeros((tau.size, 0))])
        step = np.clip(np.searchsorted(self.t, tau, side="right") - 1, 0, len(self.t) - 1)
        tracks = np.where((tau < self.t[-1])[:, None], self.tracks[step], 0.0)
        return poses.reshape(tau.size, *self.poses.shape[1:]), dollies, tracks

    def with_lead_in(self, distance: float) -> PlannedMotion:
        """The plan with a straight run of ``distance`` [m] before it, at its initial speed
        (every body moved back along the initial heading; plan time still from 0).

        Raises
        ------
        ValueError
            The plan does not start straight and moving (MBC headings apart by more than
            :data:`STRAIGHT_TOLERANCE_DEG`), or ``distance`` is negative.
        """
        if distance < 0.0:
            raise ValueError(f"lead-in distance {distance:.3f} m: the train starts ahead of "
                             f"the plan's start")
        if distance == 0.0:
            return self
        heading = self.poses[0, :, 2]
        direction = self.poses[1, 0, :2] - self.poses[0, 0, :2]
        speed = float(np.hypot(*direction)) / float(self.t[1] - self.t[0])
        travel = math.atan2(direction[1], direction[0])
        off = np.degrees(np.abs(np.angle(np.exp(1j * (heading - travel)))))  # wrapped
        if np.max(off) > STRAIGHT_TOLERANCE_DEG or speed <= 0.0:
            raise ValueError(f"the plan does not start straight and moving (headings "
                             f"{np.degrees(heading).round(1).tolist()} deg, direction of "
                             f"travel {math.degrees(travel):.1f} deg, speed {speed:.3f} m/s): "
                             f"start the run at the plan's initial state")
        duration = distance / speed
        steps = max(1, math.ceil(duration / float(self.t[1] - self.t[0])))
        back = np.arange(steps, 0, -1) * (duration / steps)  # time before the plan [s]
        along = np.array([math.cos(travel), math.sin(travel)])
        lead = np.repeat(self.poses[:1], back.size, axis=0)
        lead[:, :, :2] -= (speed * back)[:, None, None] * along
        return dataclasses.replace(
            self, t=np.concatenate([self.t[0] - back, self.t]) + back[0],
            poses=np.concatenate([lead, self.poses]),
            tracks=np.concatenate([np.repeat(self.tracks[:1], back.size, axis=0),
                                   self.tracks]),
            dollies=np.concatenate([np.repeat(self.dollies[:1], back.size, axis=0),
                                    self.dollies]),
            lead_in_s=self.lead_in_s + float(back[0]))


def planned_motion(result: Result, model: Model) -> PlannedMotion:
    """The motion of a simulated result (e.g. the re-simulation of a planned maneuver,
    :func:`chs_ocp.ocp.replay.replay`): poses, held track speeds and dolly positions.

    Parameters
    ----------
    result : Result
        A simulation of ``model`` (plant states first, inputs the 2N track speeds).
    model : Model
        The train.

    Returns
    -------
    PlannedMotion
    """
    n = model.n_mbc
    x = np.asarray(result.x, dtype=float)[:, : 6 * n].reshape(-1, n, 6)
    poses = x[:, :, :3].copy()
    u = np.asarray(result.u, dtype=float)
    if len(u) < len(result.t):
        u = np.concatenate([u, u[-1:]])
    geometry = geometry_function(model).map(len(result.t))
    dollies = np.asarray(geometry(poses.reshape(len(result.t), 3 * n).T)[0]).T
    return PlannedMotion(np.asarray(result.t, float) - float(result.t[0]), poses, u,
                         dollies.reshape(len(result.t), model.params.n_pig))


class PlanReference:
    """The poses, track speeds and dolly positions of a planned motion (module docstring).

    Parameters
    ----------
    model : Model
        The train.
    motion : PlannedMotion
        The plan.
    path : Path
        The mine path (the stop progress of every MBC: its final planned pose projected).
    period : float
        Control period [s].
    horizon : int
        Nodes after the first ``K``.
    track_speed_max : float
        Feed-forward track speeds are clipped to this [m/s].
    window : float
        How far ahead of the last phase the next one is searched [s].
    rate : float
        Plan time per second of the run, in (0, 1] (module docstring) [-].
    deviation_max : float or None
        Farthest an MBC centre may be from its planned position at the phase [m]; farther,
        :meth:`halt` gives the reason to stop the plan (the plan is the motion checked clear
        of the pillars: far from it, nothing is known), and the controller then holds the
        train at the planned poses there (:meth:`hold`). None: never.

    Attributes
    ----------
    phases : list of float
        The phase of every call so far [s of plan time].
    stop_progress : numpy.ndarray, shape (N,)
        Progress along ``path`` of every MBC's final planned pose [m].
    held : bool
        Whether the plan was stopped (:meth:`hold`).
    """

    def __init__(self, model: Model, motion: PlannedMotion, path: Path, period: float,
                 horizon: int, track_speed_max: float, window: float = 2.0,
                 rate: float = 1.0, deviation_max: float | None = None) -> None:
        if not 0.0 < rate <= 1.0:
            raise ValueError(f"PlanReference rate = {rate}: must be in (0, 1]")
        if motion.poses.shape[1] != model.n_mbc or motion.dollies.shape[1] != model.params.n_pig:
            raise ValueError(f"the plan moves {motion.poses.shape[1]} MBCs and "
                             f"{motion.dollies.shape[1]} dollies, the model has "
                             f"{model.n_mbc} and {model.params.n_pig}")
        self.model, self.motion, self.path = model, motion, path
        self.period, self.horizon, self.window = period, int(horizon), window
        self.track_speed_max, self.rate = track_speed_max, rate
        self.deviation_max = deviation_max
        final = np.column_stack([motion.poses[-1], np.zeros((model.n_mbc, 3))]).ravel()
        self.stop_progress = PathTracker(model, path).errors(final).s
        self.reset()

    def reset(self) -> None:
        """Start from the plan's beginning (a new run)."""
        self.phases: list[float] = []
        self.held = False
        self.phase_max = math.inf

    def coordinate(self) -> float | None:
        """Where the train is: the last phase [s of plan time] (None before the first call)."""
        return self.phases[-1] if self.phases else None

    def curvature_profile(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MBC 1's planned motion as ``(coordinate, arc, curvature)`` at the plan's samples:
        plan time [s], arc length of its centre [m], the curvature of its path [1/m]
        (``dtheta / ds``; 0 where it stands)."""
        poses = self.motion.poses[:, 0, :]
        ds = np.hypot(*np.diff(poses[:, :2], axis=0).T)
        dtheta = np.diff(poses[:, 2])
        moving = ds > 1e-6
        kappa = np.where(moving, dtheta / np.where(moving, ds, 1.0), 0.0)
        return (np.asarray(self.motion.t, dtype=float), np.concatenate([[0.0], np.cumsum(ds)]),
                np.concatenate([kappa, kappa[-1:]]))

    def stop_at(self, coordinate: float) -> None:
        """Bring the train to rest at the planned poses of phase ``coordinate`` [s] (checked
        clear, as every planned pose), if that is before where it stops now."""
        self.phase_max = min(self.phase_max, float(coordinate))

    def resume(self) -> None:
        """Undo :meth:`stop_at`: the whole plan again."""
        self.phase_max = math.inf

    def phase(self, q: np.ndarray) -> float:
        """The plan time nearest the measured poses ``q`` (3N,), at or after the last phase
        and at most ``window`` later [s]."""
        t = self.motion.t
        last = self.phases[-1] if self.phases else float(t[0])
        inside = (t >= last) & (t <= last + self.window)
        candidates = np.minimum(np.concatenate([[last], t[inside]]), self.phase_max)
        poses, _, _ = self.motion.at(candidates)
        measured = q.reshape(self.model.n_mbc, 3)[:, :2]
        distance = np.sum((poses[:, :, :2] - measured) ** 2, axis=(1, 2))
        return float(candidates[int(np.argmin(distance))])

    def halt(self, q: np.ndarray) -> str:
        """Why the train must stop now: an MBC centre of the measured poses ``q`` (3N,)
        farther than ``deviation_max`` from its planned position at the last phase (call it
        after the phase of ``q`` is set; ``""``: no reason)."""
        if self.deviation_max is None or not self.phases:
            return ""
        planned, _, _ = self.motion.at(np.array(self.phases[-1:]))
        off = np.hypot(*(q.reshape(self.model.n_mbc, 3)[:, :2] - planned[0, :, :2]).T)
        worst = int(np.argmax(off))
        if off[worst] <= self.deviation_max:
            return ""
        return (f"MBC {worst + 1} is {off[worst]:.2f} m from its planned position (more than "
                f"plan_deviation_max = {self.deviation_max} m): the train cannot follow the "
                f"plan")

    def hold(self) -> None:
        """Stop the plan: from now on the phase stays and the reference is the planned poses
        there, at rest. Those poses were checked clear of the pillars (the plan's
        re-simulation), so the train is brought back to a clear configuration and kept there,
        within its own clearance rows; on a floor it cannot steer on, not quite (the main job
        on a 21 deg floor: MBC 3 ends 0.31 m from the held poses,
        ``tests/test_main_job_20ft.py``)."""
        self.held = True

    def __call__(self, q: np.ndarray) -> Horizon:
        """The reference for the measured poses ``q`` (3N,) at the phase it sets."""
        if self.held:
            self.phases.append(self.phases[-1])
            poses, dollies, _ = self.motion.at(np.full(self.horizon + 1, self.phases[-1]))
            poses[:, :, 2] = _unwrap_to(poses[:, :, 2], q.reshape(self.model.n_mbc, 3)[:, 2])
            return Horizon(poses, np.zeros((self.horizon, 2 * self.model.n_mbc)), dollies)
        tau = self.phase(q)
        self.phases.append(tau)
        times = tau + self.rate * self.period * np.arange(self.horizon + 1)
        poses, dollies, tracks = self.motion.at(np.minimum(times, self.phase_max))
        poses[:, :, 2] = _unwrap_to(poses[:, :, 2], q.reshape(self.model.n_mbc, 3)[:, 2])
        tracks[times >= self.phase_max] = 0.0  # at rest where the plan was stopped
        return Horizon(poses, np.clip(self.rate * tracks[:-1], -self.track_speed_max,
                                      self.track_speed_max), dollies)


Reference = PathReference | PlanReference
"""What the NMPC tracks."""
