"""Trim: steady straight running and steady turning of one MBC or of the whole train.

Steady turning of a train is a rigid-body rotation of every body about the turn centre at the
common yaw rate ``Omega = V / R``::

                 . turn centre C (left of the path for R > 0)
               /  |
          R  /    | R
           /      |
   MBC 2 [=o=]----pig 1----[=o=] MBC 1 (at the origin, path tangent along +x)
   (arc s_2 < 0)               (s_1 = 0)

Every MBC centre lies on the reference path (a line for ``R = inf``, the circle of radius R
through the origin otherwise), moves along it at the path speed V and yaws at ``Omega``: its
velocity is tangent to the path, at the side-slip angle ``beta_i = atan2(v_y, v_x)`` to its
axis (a skid-steered MBC in a turn slides sideways: its turning centre is shifted forward),
so its heading is the path tangent minus ``beta_i`` and its body velocities are
``v_x = V cos beta``, ``v_y = V sin beta``, ``omega = V/R``; the pig angles follow from the
poses and every dolly stays at a constant ``e_D`` (``v_D = 0``).

The unknowns are the track speeds ``[VtR_i, VtL_i]`` (2N), the side-slip angles ``beta_i`` (N)
and the arc positions ``s_2..s_N`` behind MBC 1 (N - 1); the equations are the 3N body
accelerations of ``xdot = f(x, u)`` and ``e_D_k = e_D`` for the N - 1 dollies (in the smoothed
model a dolly at rest has no friction, so its position is free and must be chosen). They are
solved by CasADi's rootfinder (:func:`chs_ocp.control.steady.build_rootfinder`) from the kinematic
guess (no slip, ``beta = 0``, straight spacing).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from chs_ocp.control.steady import build_rootfinder, solve_root
from chs_ocp.mine.path import Projection
from chs_ocp.physics.model import Model

__all__ = ["ReferencePath", "Trim", "TrimError", "TrimOptions", "trim"]


def _lib(*values):
    """``casadi`` if any value is a CasADi expression, else ``numpy`` (numbers, arrays)."""
    return ca if any(isinstance(v, ca.SX | ca.MX | ca.DM) for v in values) else np


def _wrap(angle):
    """Angle wrapped to (-pi, pi] (numbers, arrays or CasADi expressions)."""
    lib = _lib(angle)
    return lib.arctan2(lib.sin(angle), lib.cos(angle))


@dataclass(frozen=True)
class ReferencePath:
    """A straight line or a circle, with its Frenet (path) coordinates.

    Parameters
    ----------
    x0, y0 : float
        Start point of the path, ``s = 0`` [m].
    heading : float
        Tangent direction at the start [rad].
    curvature : float
        Signed curvature ``1/R`` [1/m]: 0 for a line, > 0 for a left turn.

    Notes
    -----
    A pose ``(X, Y, theta)`` has path coordinates ``(s, e_y, e_psi)``: arc length of the
    nearest path point [m], lateral offset along the left normal (left positive) [m] and
    heading error ``theta - psi(s)`` [rad], with ``psi(s) = heading + curvature s``. On a
    circle ``s`` is measured from the start within half a turn (``|curvature s| <= pi``).
    """

    x0: float = 0.0
    y0: float = 0.0
    heading: float = 0.0
    curvature: float = 0.0

    @classmethod
    def from_radius(cls, radius: float) -> ReferencePath:
        """Path through the origin along +x with turn radius ``radius`` (inf: straight) [m]."""
        return cls(curvature=0.0 if math.isinf(radius) else 1.0 / radius)

    @property
    def radius(self) -> float:
        """Signed radius [m] (``inf`` for a line)."""
        return math.inf if self.curvature == 0.0 else 1.0 / self.curvature

    def pose(self, s, e_y=0.0, e_psi=0.0) -> tuple:
        """Global pose ``(X, Y, theta)`` of the path coordinates (numbers, arrays or SX)."""
        lib = _lib(s, e_y, e_psi)
        kappa = self.curvature
        psi = self.heading + kappa * s
        if kappa == 0.0:
            px = self.x0 + s * math.cos(self.heading)
            py = self.y0 + s * math.sin(self.heading)
        else:
            px = self.x0 + (lib.sin(psi) - math.sin(self.heading)) / kappa
            py = self.y0 - (lib.cos(psi) - math.cos(self.heading)) / kappa
        return px - e_y * lib.sin(psi), py + e_y * lib.cos(psi), psi + e_psi

    def coordinates(self, x, y, theta) -> tuple:
        """Path coordinates ``(s, e_y, e_psi)`` of a pose (numbers, arrays or SX)."""
        lib = _lib(x, y, theta)
        kappa, h = self.curvature, self.heading
        dx, dy = x - self.x0, y - self.y0
        if kappa == 0.0:
            s = dx * math.cos(h) + dy * math.sin(h)
            e_y = -dx * math.sin(h) + dy * math.cos(h)
            return s, e_y, _wrap(theta - h)
        # centre C = start + n0 / kappa; the radius vector turns by kappa s along the path
        cx, cy = -math.sin(h) / kappa - dx, math.cos(h) / kappa - dy  # point -> centre
        r0x, r0y = math.sin(h) / kappa, -math.cos(h) / kappa  # centre -> start
        turned = lib.arctan2(r0x * -cy - r0y * -cx, r0x * -cx + r0y * -cy)
        s = turned / kappa
        e_y = 1.0 / kappa - math.copysign(1.0, kappa) * lib.sqrt(cx**2 + cy**2)
        return s, e_y, _wrap(theta - h - turned)

    def point(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Pose and curvature at arc length ``s`` (the interface of :meth:`Path.point`).

        Parameters
        ----------
        s : float or array_like
            Arc length [m].

        Returns
        -------
        x, y, heading, curvature : numpy.ndarray
            Of the shape of ``s`` [m, m, rad, 1/m].
        """
        s = np.asarray(s, dtype=float)
        return (*self.pose(s), np.full(s.shape, self.curvature))

    def project(self, x, y, heading=None, s_guess=None, window: float = math.inf) -> Projection:
        """Nearest path point of positions (the interface of :meth:`Path.project`).

        Parameters
        ----------
        x, y : float or array_like
            Positions [m] (broadcast together).
        heading : float or array_like, optional
            Headings [rad] for the heading error.
        s_guess : float or array_like, optional
            Previous progress [m]: on a circle ``s`` is continued from it (the turn nearest
            to it) instead of being taken within half a turn of the start.
        window : float
            Unused (a line or circle has one nearest point); kept for the common interface.

        Returns
        -------
        chs_ocp.mine.path.Projection
            ``s`` [m], ``lateral`` [m] (left positive), ``heading_err`` [rad] or None.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        theta = np.zeros(x.shape) if heading is None else np.broadcast_to(heading, x.shape)
        s, e_y, e_psi = self.coordinates(x, y, theta)
        if s_guess is not None:
            s = s_guess + self.arc_difference(s, np.asarray(s_guess, dtype=float))
        return Projection(np.asarray(s, dtype=float), np.asarray(e_y, dtype=float),
                          None if heading is None else np.asarray(e_psi, dtype=float))

    def arc_difference(self, s_ahead, s_behind):
        """Arc length from ``s_behind`` to ``s_ahead`` [m] (on a circle, within half a turn)."""
        if self.curvature == 0.0:
            return s_ahead - s_behind
        return _wrap(self.curvature * (s_ahead - s_behind)) / self.curvature


@dataclass(frozen=True)
class TrimOptions:
    """Options of :func:`trim`.

    Parameters
    ----------
    e_d : float or None
        Dolly position of every dolly [m]; None: middle of the travel range.
    max_track_speed : float
        Limit on ``|VtR|, |VtL|`` [m/s]; a trim beyond it is an error (default: no limit).
    tol : float
        Max-norm of the residual accepted [m/s^2, rad/s^2, m].
    max_iter : int
        Newton iterations of the rootfinder.
    """

    e_d: float | None = None
    max_track_speed: float = math.inf
    tol: float = 1e-9
    max_iter: int = 100

    def __post_init__(self) -> None:
        if not self.max_track_speed > 0.0:
            raise ValueError(f"max_track_speed must be > 0 [m/s], got {self.max_track_speed}")
        if not (math.isfinite(self.tol) and self.tol > 0.0):
            raise ValueError(f"tol must be a positive number, got {self.tol}")
        if self.max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {self.max_iter}")


class TrimError(ValueError):
    """No trim exists (or none was found) for the requested speed and radius.

    Attributes
    ----------
    kind : str
        Why: ``"geometry"`` (the train does not fit on the path: a pig out of reach, a dolly
        beyond its travel), ``"traction"`` (the rootfinder found no steady turn: the tracks
        cannot hold it) or ``"track speed"`` (the turn needs a track beyond
        ``TrimOptions.max_track_speed``).
    """

    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class Trim:
    """A steady motion: state, input and how it sits on its reference path.

    Unpacks as ``x, u = trim(...)``.

    Attributes
    ----------
    x : numpy.ndarray, shape (6N,)
        State at ``t = 0`` (MBC 1 at the origin, path tangent along +x).
    u : numpy.ndarray, shape (2N,)
        Track speeds [m/s].
    speed : float
        Path speed of every MBC centre [m/s].
    radius : float
        Signed turn radius [m] (inf: straight).
    path : ReferencePath
        The line or circle through every MBC centre.
    sideslip : numpy.ndarray, shape (N,)
        ``beta_i = atan2(vy_i, vx_i)`` [rad]: the heading is the path tangent minus it.
    arc : numpy.ndarray, shape (N,)
        Arc positions ``s_i`` of the MBC centres (``s_1 = 0``) [m].
    e_d : float
        Dolly position of every dolly [m].
    residual : float
        Max-norm of the trim equations at the solution.
    """

    x: np.ndarray
    u: np.ndarray
    speed: float
    radius: float
    path: ReferencePath
    sideslip: np.ndarray
    arc: np.ndarray
    e_d: float
    residual: float = field(default=0.0)

    def __iter__(self):
        yield self.x
        yield self.u

    def to_dict(self) -> dict:
        """JSON-able summary (lists, SI units)."""
        return {
            "speed_m_s": self.speed,
            "radius_m": self.radius,
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "sideslip_rad": self.sideslip.tolist(),
            "arc_m": self.arc.tolist(),
            "e_d_m": self.e_d,
            "residual": self.residual,
        }


def _train_state(model: Model, path: ReferencePath, speed, beta, arc):
    """State of a train in steady motion on ``path`` (SX or numbers), arcs ``s_i``."""
    parts = []
    for j in range(model.n_mbc):
        x, y, psi = path.pose(arc[j])
        parts += [x, y, psi - beta[j], speed * ca.cos(beta[j]), speed * ca.sin(beta[j]),
                  speed * path.curvature]
    return ca.vertcat(*parts)


@functools.lru_cache(maxsize=64)
def _trim_root(model: Model, path: ReferencePath, tol: float, max_iter: int):
    """Residual ``g(z, [V; e_D])`` of the trim equations and its rootfinder (built once)."""
    n = model.n_mbc
    z = ca.SX.sym("z", 4 * n - 1)
    p = ca.SX.sym("p", 2)
    u, beta = z[: 2 * n], z[2 * n : 3 * n]
    arc = ca.vertcat(0.0, z[3 * n :])
    x = _train_state(model, path, p[0], beta, arc)
    xdot = model.dynamics()(x, u)
    rows = [xdot[6 * j + 3 : 6 * j + 6] for j in range(n)]
    if n > 1:
        rows.append(model.functions().reach(x)[1][: n - 1] - p[1])
    residual = ca.Function("trim", [z, p], [ca.vertcat(*rows)], ["z", "p"], ["g"])
    return build_rootfinder(residual, tol, max_iter), residual


def trim(
    model: Model, speed: float, radius: float = math.inf, options: TrimOptions | None = None
) -> Trim:
    """Steady straight running or steady turning of the model at a speed and radius.

    Parameters
    ----------
    model : Model
        One MBC or a chain (``tail = false``; a tail dolly on a fixed rail cannot turn
        with the train).
    speed : float
        Path speed of MBC 1's centre (= every MBC's) [m/s], ``!= 0``; its forward
        component is ``speed cos(beta_1)``, and ``beta`` is of order 1e-3 rad.
    radius : float
        Signed radius of the circle of the MBC centres [m]: > 0 left turn, < 0 right
        turn, ``inf`` straight (default).
    options : TrimOptions, optional
        Dolly position, track-speed limit, tolerances.

    Returns
    -------
    Trim
        Unpacks as ``(x, u)``: x (nx,) with MBC 1 at the origin moving along +x (the path
        tangent), u (2N,) [m/s]. For the relaxed formulation the trim of its seed model
        (:meth:`Model.seed`) with the extra states at their fixed point: the same motion.

    Raises
    ------
    TrimError
        If the rootfinder does not converge (e.g. tracks that cannot overcome the turning
        resistance), the train does not fit on the circle (a pig out of reach, a dolly
        beyond its travel limits), or a track speed exceeds ``max_track_speed``.
    """
    opts = options or TrimOptions()
    if model.relaxed:  # the relaxed formulation has the seed's steady states, exactly
        found = trim(model.seed(), speed, radius, options)
        return replace(found, x=model.extend(found.x, found.u))
    if model.params.tail:
        raise ValueError("trim: a tail = true train (fixed tailpiece rail) has no steady motion")
    if not (math.isfinite(speed) and speed != 0.0):
        raise ValueError(f"speed must be a nonzero finite number [m/s], got {speed}")
    if radius == 0.0 or math.isnan(radius):
        raise ValueError(f"radius must be nonzero (inf: straight) [m], got {radius}")
    dolly = model.params.dolly
    e_d = 0.5 * (dolly.travel_min + dolly.travel_max) if opts.e_d is None else float(opts.e_d)
    path = ReferencePath.from_radius(float(radius))
    n = model.n_mbc
    spacing = [m.rear_pin_offset + model.params.pig.length + e_d for m in model.params.mbcs]
    guess = np.concatenate([
        np.ravel([[speed * (1 + 0.5 * m.tread * path.curvature),
                   speed * (1 - 0.5 * m.tread * path.curvature)] for m in model.params.mbcs]),
        np.zeros(n),
        -np.cumsum(spacing[: n - 1]),
    ])
    rootfinder, residual = _trim_root(model, path, opts.tol, opts.max_iter)
    z, norm = solve_root(rootfinder, residual, guess, [speed, e_d])
    u, beta = z[: 2 * n], z[2 * n : 3 * n]
    arc = np.concatenate([[0.0], z[3 * n :]])
    x = np.asarray(_train_state(model, path, speed, beta, arc), dtype=float).ravel()
    what = f"no trim at speed {speed:g} m/s and radius {radius:g} m"
    problem = model.check_state(x) if np.all(np.isfinite(x)) else "non-finite state"
    if problem:
        raise TrimError(f"{what}: the train does not fit on the path ({problem})", "geometry")
    if not norm <= opts.tol:
        raise TrimError(
            f"{what}: the rootfinder did not converge (residual {norm:.2e} > tol {opts.tol:g}); "
            "the tracks cannot hold this turn", "traction"
        )
    fastest = float(np.max(np.abs(u)))
    if fastest > opts.max_track_speed:
        raise TrimError(
            f"{what}: it needs a track speed of {fastest:.3f} m/s, beyond the limit "
            f"max_track_speed = {opts.max_track_speed:g} m/s", "track speed"
        )
    return Trim(x=x, u=u, speed=float(speed), radius=float(radius), path=path,
                sideslip=beta, arc=arc, e_d=e_d, residual=norm)
