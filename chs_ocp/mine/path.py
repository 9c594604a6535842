"""Paths through the mine: straight segments and curvature-continuous turns, in arc length.

A path is a chain of :class:`Straight` and :class:`Turn` segments from a start pose
(:mod:`chs_ocp.mine.segments`: straights and clothoid - arc - clothoid turns, curvature
continuous). :func:`place_train` lays a train along a path.

Decisions of this module:

- The geometry of :meth:`Path.point` is exact: every piece of a segment is integrated by
  Gauss-Legendre quadrature from its start (:func:`chs_ocp.mine.segments.advance`).
- Outside ``[0, length]`` the path continues as straight lines along its end headings, so a
  train laid out behind its start, or an optimizer's progress variable slightly beyond the end,
  stays well defined.
- The CasADi functions of :meth:`Path.functions` are cubic B-spline interpolants of ``x, y,
  heading, curvature`` on a uniform arc-length grid of spacing ``resolution`` over
  ``[-extension, length + extension]``: twice continuously differentiable in ``s``, with
  interpolation errors of order ``resolution^4`` (far below a millimetre at the default).
  Outside that range the splines extrapolate and are not meaningful.
- Headings are continuous (not wrapped); heading errors are wrapped to ``(-pi, pi]``.
- The lateral offset is positive to the left of the path.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from chs_ocp.mine.segments import Segment, Straight, Turn, advance, positive
from chs_ocp.physics.model import Model

__all__ = [
    "Frenet",
    "Path",
    "PathFunctions",
    "Projection",
    "Segment",
    "Straight",
    "Turn",
    "place_train",
]

_CHUNK = 256  # points per block of the global nearest-point search


class PathFunctions(NamedTuple):
    """The CasADi functions of a path (see :meth:`Path.functions`).

    Attributes
    ----------
    path : casadi.Function
        ``path(s) -> (x, y, heading, curvature)`` [m, m, rad, 1/m] of the arc length s [m].
    frenet : casadi.Function
        ``frenet(x, y, heading, s) -> (lateral, heading_err, along)``: offsets of a pose from
        the path point at ``s`` (see :class:`Frenet`).
    """

    path: ca.Function
    frenet: ca.Function


class Frenet(NamedTuple):
    """Offsets of a pose ``(x, y, heading)`` from the path point at progress ``s``.

    Attributes
    ----------
    lateral : casadi.SX or casadi.MX or casadi.DM
        Offset along the path's left normal [m].
    heading_err : casadi.SX or casadi.MX or casadi.DM
        ``heading - path heading`` wrapped to ``(-pi, pi]`` [rad].
    along : casadi.SX or casadi.MX or casadi.DM
        Offset along the path tangent [m]: zero when ``s`` is the projection (the
        orthogonality condition an optimizer imposes when it carries ``s`` as a variable).
    """

    lateral: object
    heading_err: object
    along: object


class Projection(NamedTuple):
    """Nearest path point of a position (see :meth:`Path.project`); arrays of the input shape.

    Attributes
    ----------
    s : numpy.ndarray
        Progress (arc length) of the nearest point [m].
    lateral : numpy.ndarray
        Signed offset, left positive [m].
    heading_err : numpy.ndarray or None
        ``heading - path heading`` wrapped to ``(-pi, pi]`` [rad]; None without a heading.
    """

    s: np.ndarray
    lateral: np.ndarray
    heading_err: np.ndarray | None


def _wrap(angle):
    """Angle wrapped to ``(-pi, pi]`` (numpy or CasADi)."""
    lib = np if isinstance(angle, np.ndarray | float) else ca
    return lib.arctan2(lib.sin(angle), lib.cos(angle))


@dataclass(frozen=True, eq=False)
class Path:
    """A path from a start pose through straight segments and turns.

    Attributes
    ----------
    start : tuple of float
        ``(x [m], y [m], heading [rad])`` at ``s = 0``.
    segments : tuple of Straight or Turn
        In order of travel.
    resolution : float
        Arc-length spacing of the spline grid of :meth:`functions` and of the coarse search of
        :meth:`project` [m], > 0.
    extension : float
        Straight continuation before the start and after the end covered by the splines [m],
        >= 0 (long enough for a train laid out behind ``s = 0``).
    """

    start: tuple[float, float, float]
    segments: tuple[Segment, ...]
    resolution: float = 0.1
    extension: float = 50.0
    length: float = field(init=False, default=0.0)
    """Arc length from the start to the end of the last segment [m] (computed)."""

    def __post_init__(self) -> None:
        start = tuple(float(v) for v in self.start)
        if len(start) != 3 or not all(map(math.isfinite, start)):
            raise ValueError(f"Path.start: must be (x [m], y [m], heading [rad]), got {start}")
        segments = tuple(self.segments)
        if not segments or not all(isinstance(g, Straight | Turn) for g in segments):
            raise ValueError("Path.segments: must be a non-empty sequence of Straight or Turn")
        positive("Path", "resolution", self.resolution, "m")
        if not (math.isfinite(self.extension) and self.extension >= 0.0):
            raise ValueError(f"Path.extension: must be >= 0 [m], got {self.extension!r}")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "segments", segments)
        # pieces: a straight lead-in from s = -extension, the segments, a straight lead-out
        specs = [(self.extension, 0.0, 0.0)]
        specs += [piece for segment in segments for piece in segment.pieces()]
        specs.append((self.extension, 0.0, 0.0))
        heading = start[2]
        xy = np.array(start[:2]) - self.extension * np.array([math.cos(heading),
                                                                math.sin(heading)])
        s0, rows = -self.extension, []
        for length, kappa0, rate in specs:
            rows.append((s0, xy[0], xy[1], heading, kappa0, rate))
            end, theta, _ = advance(xy[None, :], np.array([heading]), np.array([kappa0]),
                                     np.array([rate]), np.array([length]))
            s0, xy, heading = s0 + length, end[0], float(theta[0])
        object.__setattr__(self, "_pieces", np.array(rows))
        object.__setattr__(self, "length", s0 - self.extension)

    @classmethod
    def from_segments(cls, start: Sequence[float], segments: Sequence[Segment],
                      resolution: float = 0.1, extension: float = 50.0) -> Path:
        """Build a path (parameters as the class attributes)."""
        return cls(tuple(start), tuple(segments), resolution, extension)

    def point(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact pose and curvature at arc length ``s`` (straight continuation outside).

        Parameters
        ----------
        s : float or array_like
            Arc length [m], any shape.

        Returns
        -------
        x, y, heading, curvature : numpy.ndarray
            Of the shape of ``s`` [m, m, rad, 1/m].
        """
        s = np.asarray(s, dtype=float)
        flat = s.ravel()
        pieces = self._pieces
        idx = np.clip(np.searchsorted(pieces[:, 0], flat, side="right") - 1, 0, len(pieces) - 1)
        row = pieces[idx]
        xy, heading, kappa = advance(row[:, 1:3], row[:, 3], row[:, 4], row[:, 5],
                                      flat - row[:, 0])
        return tuple(v.reshape(s.shape) for v in (xy[:, 0], xy[:, 1], heading, kappa))

    @functools.cached_property
    def _grid_points(self) -> np.ndarray:
        """Positions (G, 2) of the points of :attr:`grid` [m] (computed once)."""
        return np.stack(self.point(self.grid)[:2], axis=-1)

    @functools.cached_property
    def grid(self) -> np.ndarray:
        """Arc-length grid of the splines, ``[-extension, length + extension]``, (G,) [m]."""
        span = self.length + 2.0 * self.extension
        count = math.ceil(span / self.resolution) + 1
        return np.linspace(-self.extension, self.length + self.extension, count)

    @functools.cached_property
    def _functions(self) -> PathFunctions:
        values = self.point(self.grid)
        s = ca.SX.sym("s")
        splines = [ca.interpolant(f"path_{name}", "bspline", [self.grid], v)(s)
                   for name, v in zip(("x", "y", "heading", "curvature"), values, strict=True)]
        path = ca.Function("path", [s], splines, ["s"], ["x", "y", "heading", "curvature"])
        x, y, heading = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("heading")
        px, py, ph, _ = path(s)
        dx, dy = x - px, y - py
        lateral = -ca.sin(ph) * dx + ca.cos(ph) * dy
        along = ca.cos(ph) * dx + ca.sin(ph) * dy
        frenet = ca.Function("frenet", [x, y, heading, s], [lateral, _wrap(heading - ph), along],
                             ["x", "y", "heading", "s"], ["lateral", "heading_err", "along"])
        return PathFunctions(path, frenet)

    def functions(self) -> PathFunctions:
        """The CasADi functions of the path, built once (B-splines, see the module notes)."""
        return self._functions

    def frenet(self, x, y, heading, s) -> Frenet:
        """Offsets of a pose from the path point at progress ``s`` (CasADi expressions).

        Parameters
        ----------
        x, y, heading : casadi.SX, casadi.MX, casadi.DM or float
            Pose [m, m, rad] (e.g. the geometric centre of an MBC).
        s : casadi.SX, casadi.MX, casadi.DM or float
            Progress [m]: a decision variable constrained by ``along == 0``, or a given value.

        Returns
        -------
        Frenet
            ``lateral`` [m] (left positive), ``heading_err`` [rad], ``along`` [m].
        """
        return Frenet(*self._functions.frenet(x, y, heading, s))

    def project(self, x, y, heading=None, s_guess=None, window: float = 10.0) -> Projection:
        """Nearest point of the (extended) path: progress, lateral offset, heading error.

        A search over the grid of :attr:`grid` (global, or within ``window`` of ``s_guess``)
        followed by Newton steps on the exact geometry, kept within one grid step.

        Parameters
        ----------
        x, y : float or array_like
            Positions [m] (broadcast together).
        heading : float or array_like, optional
            Headings [rad] for the heading error.
        s_guess : float or array_like, optional
            Expected progress [m]: search only ``|s - s_guess| <= window`` (keeps a tracked
            point on its own branch where the path passes close to itself).
        window : float
            Half-width of the local search [m].

        Returns
        -------
        Projection
            Arrays of the broadcast shape of ``x`` and ``y``.
        """
        px, py = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        shape, points = px.shape, np.stack([px.ravel(), py.ravel()], axis=-1)
        grid, xy = self.grid, self._grid_points
        guess = None if s_guess is None else np.broadcast_to(s_guess, shape).ravel()
        nearest = np.empty(len(points), dtype=int)
        for lo in range(0, len(points), _CHUNK):
            d2 = ((points[lo:lo + _CHUNK, None, :] - xy[None, :, :]) ** 2).sum(axis=-1)
            if guess is not None:
                d2[np.abs(grid[None, :] - guess[lo:lo + _CHUNK, None]) > window] = np.inf
            nearest[lo:lo + _CHUNK] = np.argmin(d2, axis=1)
        s_near = grid[nearest]
        s = s_near.copy()
        for _ in range(8):
            rx, ry, theta, kappa = self.point(s)
            dx, dy = points[:, 0] - rx, points[:, 1] - ry
            along = np.cos(theta) * dx + np.sin(theta) * dy
            lateral = -np.sin(theta) * dx + np.cos(theta) * dy
            denom = 1.0 - kappa * lateral
            step = along / np.where(denom > 0.1, denom, 1.0)
            s = np.clip(s + step, s_near - self.resolution, s_near + self.resolution)
        rx, ry, theta, _ = self.point(s)
        lateral = -np.sin(theta) * (points[:, 0] - rx) + np.cos(theta) * (points[:, 1] - ry)
        err = None if heading is None else _wrap(
            np.broadcast_to(heading, shape).ravel() - theta).reshape(shape)
        return Projection(s.reshape(shape), lateral.reshape(shape), err)


def place_train(model: Model, path: Path, s_head: float, speed: float = 0.0) -> np.ndarray:
    """Lay the train along a path: every MBC centre on it, heading along it, dollies mid-travel.

    MBC 1's centre is at progress ``s_head``. MBC ``i+1`` is at the progress ``s`` behind
    MBC ``i`` (the nearest behind it) at which its dolly, at mid-travel
    ``e_mid = (travel_min + travel_max) / 2`` on its axis, lies one pig length from the rear
    pin of MBC ``i``: ``|pin_i - r(s) - e_mid u(s)| = L`` (a scalar root, Brent's method).
    The loop closure then gives ``e_D = e_mid`` exactly.

    Parameters
    ----------
    model : Model
        The train (``tail = false``).
    path : Path
        The path.
    s_head : float
        Progress of MBC 1's centre [m].
    speed : float
        Forward speed of every MBC [m/s]; the yaw rate is ``speed x`` the path curvature at
        the MBC (pigs and dollies are not states, so any MBC velocities are consistent).

    Returns
    -------
    numpy.ndarray, shape (nx,)
        State ``[X, Y, theta, vx, vy, omega]`` per MBC (relaxed formulation: then the extra
        states at their fixed point for the no-slip track speeds, ``Model.extend``).

    Raises
    ------
    ValueError
        A ``tail = true`` model (its rail fixes the last pig: place the rail from this state
        instead), or a path too tightly curved to place the next MBC.
    """
    params = model.params
    if params.tail:
        raise ValueError("place_train lays out a train without a tail; with tail = true the "
                         "belt-tailpiece rail fixes the last pig (Model.with_tail_rail)")
    e_mid = 0.5 * (params.dolly.travel_min + params.dolly.travel_max)
    length = params.pig.length
    progress = [float(s_head)]
    for front in params.mbcs[:-1]:
        x, y, theta, _ = path.point(progress[-1])
        pin = np.array([x - front.rear_pin_offset * np.cos(theta),
                        y - front.rear_pin_offset * np.sin(theta)])

        def gap(s: float, pin: np.ndarray = pin) -> float:
            xb, yb, thb, _ = path.point(s)
            return math.hypot(pin[0] - xb - e_mid * np.cos(thb),
                              pin[1] - yb - e_mid * np.sin(thb)) - length

        top = progress[-1] - front.rear_pin_offset - e_mid  # the dolly at the pin: gap ~ -L
        trial = top - np.arange(0.0, 2.0 * length + path.resolution, 0.25)
        values = np.array([gap(s) for s in trial])
        outside = np.flatnonzero(values > 0.0)
        if values[0] >= 0.0 or not outside.size:
            raise ValueError(f"cannot place the MBC behind progress {progress[-1]:g} m: the "
                             "path is too tightly curved for the pig")
        k = outside[0]
        progress.append(brentq(gap, trial[k], trial[k - 1], xtol=1e-12))
    x, y, theta, kappa = path.point(np.array(progress))
    plant = np.stack([x, y, theta, np.full_like(x, speed), np.zeros_like(x), speed * kappa],
                     axis=-1).ravel()
    tracks = np.ravel([[speed * (1.0 + 0.5 * m.tread * k), speed * (1.0 - 0.5 * m.tread * k)]
                       for m, k in zip(params.mbcs, np.atleast_1d(kappa), strict=True)])
    state = model.extend(plant, tracks)  # relaxed: the extra states at rest for these speeds
    problem = model.check_state(state)
    if problem is not None:
        raise ValueError(f"place_train: inconsistent state: {problem}")
    return state
