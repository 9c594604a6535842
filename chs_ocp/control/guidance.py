"""Pure-pursuit path following for every MBC: a baseline controller and the OCP's warm start.

Each MBC steers towards the point of the path a lookahead distance ahead of its own projection
(curvature command ``kappa = 2 sin(alpha) / L_d``, ``alpha`` the bearing of that point in the
MBC frame) and turns it into track speeds ``V (1 +- kappa B / 2)``. The followers adjust their
speed to keep their dolly near mid-travel (``V_i = V + k (e_D,i - e_mid)``: a dolly pushed
forward means the MBC lags). The step protocol is ``controller.step(t, x) -> u``; a
controller is callable as ``u(t, x)``, so it plugs into :func:`chs_ocp.sim.simulate`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from chs_ocp.mine.path import Path
from chs_ocp.physics.model import Model


@dataclass(frozen=True)
class PursuitOptions:
    """Gains of the pure-pursuit follower.

    Attributes
    ----------
    speed : float
        Commanded speed of MBC 1 [m/s].
    lookahead : float
        Lookahead distance along the path [m].
    dolly_gain : float
        Speed correction per metre of dolly offset from mid-travel [1/s].
    max_track_speed : float
        Track-speed saturation [m/s].
    """

    speed: float = 0.5
    lookahead: float = 4.0
    dolly_gain: float = 0.3
    max_track_speed: float = 1.0

    def __post_init__(self) -> None:
        for name in ("speed", "lookahead", "max_track_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PursuitOptions.{name} must be > 0, got {getattr(self, name)}")


@dataclass
class PurePursuit:
    """Pure-pursuit controller of a train along a path (step protocol ``step(t, x) -> u``).

    Attributes
    ----------
    model : Model
        The train.
    path : Path
        The path to follow.
    options : PursuitOptions
        Gains and limits.
    """

    model: Model
    path: Path
    options: PursuitOptions = field(default_factory=PursuitOptions)
    _progress: list[float | None] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        self._progress = [None] * self.model.n_mbc

    def progress(self, x) -> np.ndarray:
        """Arc length of every MBC centre's projection on the path [m], shape (N,)."""
        out = []
        for j in range(self.model.n_mbc):
            proj = self.path.project(x[6 * j], x[6 * j + 1], s_guess=self._progress[j])
            self._progress[j] = float(proj.s)
            out.append(float(proj.s))
        return np.array(out)

    def step(self, t: float, x) -> np.ndarray:
        """Track speeds ``[VtR_1, VtL_1, ...]`` [m/s] for the state ``x`` at time ``t``."""
        del t  # time-invariant
        x = np.asarray(x, dtype=float)
        opts, params = self.options, self.model.params
        s_now = self.progress(x)
        e_d = self._dolly_positions(x)
        mid = 0.5 * (params.dolly.travel_min + params.dolly.travel_max)
        u = []
        for j, m in enumerate(params.mbcs):
            px, py, _, _ = self.path.point(s_now[j] + opts.lookahead)
            theta = x[6 * j + 2]
            dx, dy = float(px) - x[6 * j], float(py) - x[6 * j + 1]
            bearing = math.atan2(dy, dx) - theta
            kappa = 2.0 * math.sin(bearing) / max(math.hypot(dx, dy), 1e-6)
            speed = opts.speed + (opts.dolly_gain * (e_d[j - 1] - mid) if j > 0 else 0.0)
            half = 0.5 * m.tread * kappa
            tracks = np.array([speed * (1.0 + half), speed * (1.0 - half)])
            peak = np.max(np.abs(tracks))  # scale both tracks: keeps the curvature
            u.append(tracks * min(1.0, opts.max_track_speed / peak) if peak > 0 else tracks)
        return np.concatenate(u)

    __call__ = step

    def _dolly_positions(self, x) -> np.ndarray:
        if self.model.n_mbc == 1:
            return np.zeros(0)
        _, e_d = self.model.functions().reach(x)
        return np.array(e_d).ravel()
