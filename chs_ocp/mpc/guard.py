"""The steering guard: the train stopped before a turn its floor cannot hold.

The NMPC's kinematics are identified on the model file's floor; on a floor past steerability
the tracks saturate in the turn and the train crawls, off its reference (issue 13's three-key
floor). Beside the moving-horizon estimator (``[mpc.estimation] guard``), the guard checks the
floor the estimator believes after each of its solves with
:func:`chs_ocp.control.steerability.tightest_radius` at the NMPC's speed: where the floor's limit
is traction or the track speed, curvature tighter than ``RADIUS_MARGIN`` times its tightest
radius cannot be held, and where every turn is creep (the exact floor holds none, Wong's
condition), no curvature beyond ``STRAIGHT_CURVATURE`` can. If MBC 1's reference ahead has
such curvature, the guard moves the reference's stop so that MBC 1 comes to rest
``lead`` (its half body length and ``STOP_LEAD``) before it: on the path reference at that
progress, on a planned maneuver at the planned poses of that phase (clear of the pillars, as
every planned pose). A later estimate that holds the turn lifts the stop (the first windows
lean on the model file's floor; a stopped train gives the estimator nothing new, so a stop
before the turn usually stays). The events are in the run's summary. A geometric limit is not
the floor's: the maneuver planner and the clearance rows deal with it, so the guard leaves it
alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from chs_ocp.control.steerability import Steerability, tightest_radius
from chs_ocp.mpc.reference import Reference
from chs_ocp.physics.model import Model

__all__ = ["RADIUS_MARGIN", "STOP_LEAD", "STRAIGHT_CURVATURE", "GuardEvent", "SteeringGuard"]

RADIUS_MARGIN = 1.1
"""Curvature up to ``1 / (RADIUS_MARGIN R*)`` counts as holdable (R*: the tightest steady
turn): tracking a turn needs some authority beyond the steady one."""

STRAIGHT_CURVATURE = 1e-3
"""Curvature [1/m] below which a reference counts as straight (a 1 km radius)."""

STOP_LEAD = 1.0
"""Distance [m] between MBC 1's front and the start of the turn when it stops."""


@dataclass(frozen=True)
class GuardEvent:
    """One check of the guard that stopped the train.

    Attributes
    ----------
    t : float
        Time of the check [s].
    action : str
        ``"stop"`` or ``"resume"`` (a later estimate holds the turn).
    floor : dict of str to float
        The floor checked (``terrain.<key>``: value).
    steerability : Steerability
        Its tightest steady turn at the NMPC's speed.
    turn_radius : float
        Radius of the reference's tightest turn ahead [m] (inf: none).
    turn_at : float
        MBC 1's arc length along its reference where the first turn it cannot hold starts [m]
        (nan on resume).
    stop_at : float
        The reference coordinate where MBC 1 is to stop (path progress [m] or plan phase [s];
        nan on resume).
    """

    t: float
    action: str
    floor: dict[str, float]
    steerability: Steerability
    turn_radius: float
    turn_at: float
    stop_at: float

    def message(self) -> str:
        """One line for the summary."""
        floor = ", ".join(f"{k.split('.')[-1]} = {v:.3g}" for k, v in self.floor.items())
        if self.action == "resume":
            return (f"at t = {self.t:.1f} s the floor ({floor}) holds the turns ahead "
                    f"({self.steerability.summary()}): the train goes on")
        return (f"at t = {self.t:.1f} s the floor ({floor}) allows no turn of radius "
                f"{self.turn_radius:.3g} m ({self.steerability.summary()}): the train stops "
                f"before the turn at {self.turn_at:.1f} m of MBC 1's reference")

    def to_dict(self) -> dict:
        """JSON-ready."""
        s = self.steerability
        return {"t_s": self.t, "action": self.action, "floor": dict(self.floor),
                "tightest_radius_m": s.radius,
                "limit": s.limit, "creep": s.creep, "turn_radius_m": self.turn_radius,
                "turn_at_m": self.turn_at, "stop_at": self.stop_at, "message": self.message()}


class SteeringGuard:
    """Stops the NMPC's reference before a turn the floor cannot hold (module docstring).

    Parameters
    ----------
    model : Model
        The controller's model (the floor keys checked replace its terrain values).
    reference : PathReference or PlanReference
        The NMPC's reference.
    speed : float
        The NMPC's speed [m/s].
    track_speed_max : float
        The NMPC's track speed limit [m/s].
    """

    def __init__(self, model: Model, reference: Reference, speed: float,
                 track_speed_max: float) -> None:
        self.model, self.reference = model, reference
        self.speed, self.track_speed_max = speed, track_speed_max
        self.coordinate, self.arc, kappa = reference.curvature_profile()
        self.curvature = np.abs(kappa)
        self.lead = 0.5 * model.params.mbcs[0].body_length + STOP_LEAD
        self.events: list[GuardEvent] = []
        self.checks = 0

    @property
    def stopped(self) -> GuardEvent | None:
        """The stop in force, if any."""
        return self.events[-1] if self.events and self.events[-1].action == "stop" else None

    def check(self, t: float, floor: dict[str, float]) -> GuardEvent | None:
        """Check ``floor`` (``terrain.<key>``: value) against the reference ahead of MBC 1 at
        time ``t`` [s]: stop the reference before a turn it cannot hold, or lift a stop the
        floor no longer calls for.

        Returns
        -------
        GuardEvent or None
            The stop or the resumption, or None (nothing changed, or the reference has not
            started).
        """
        now = self.reference.coordinate()
        if now is None:
            return None
        self.checks += 1
        found = tightest_radius(self.model.with_terrain(floor), self.speed, self.track_speed_max,
                                rtol=1e-2)
        ahead = self.coordinate >= now
        tightest = 1.0 / max(float(np.max(self.curvature[ahead], initial=0.0)), 1e-12)
        beyond = np.flatnonzero(ahead & (self.curvature > self._limit(found)))
        if beyond.size == 0:
            if self.stopped is None:
                return None
            self.reference.resume()
            event = GuardEvent(float(t), "resume", dict(floor), found, tightest, math.nan,
                               math.nan)
        else:
            if self.stopped is not None:
                return None
            first = int(beyond[0])
            here = float(np.interp(now, self.coordinate, self.arc))
            stop_arc = max(here, float(self.arc[first]) - self.lead)
            stop = max(float(np.interp(stop_arc, self.arc, self.coordinate)), now)
            self.reference.stop_at(stop)
            event = GuardEvent(float(t), "stop", dict(floor), found, tightest,
                               float(self.arc[first]), stop)
        self.events.append(event)
        return event

    @staticmethod
    def _limit(found: Steerability) -> float:
        """The largest curvature [1/m] the floor holds (module docstring)."""
        if found.limit in ("geometry", "none"):
            return math.inf
        if found.creep or math.isinf(found.radius):
            return STRAIGHT_CURVATURE
        return max(STRAIGHT_CURVATURE, 1.0 / (RADIUS_MARGIN * found.radius))

    def summary(self) -> dict:
        """JSON-ready: the checks made, every stop and resumption, the stop in force."""
        stopped = self.stopped
        return {"checks": self.checks, "events": [e.to_dict() for e in self.events],
                "stopped": None if stopped is None else stopped.to_dict()}
