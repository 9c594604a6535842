"""The NMPC's prediction model: a slip-aware kinematic train identified from the full model.

The full chain model is stiff (the smoothed track slip and the dolly Coulomb friction give
eigenvalues of order -1e3 to -1e4 1/s, see :mod:`chs_ocp.control.steady`), so predicting it over a
4 s horizon at a 0.2 s control period would need an implicit transcription and far more than
the control period to solve. Over the horizon of a path-following controller the MBC's
velocities are, however, in quasi-steady equilibrium with the track speeds: the fast modes
settle in well under 0.1 s. The NMPC therefore predicts with the instantaneous-centre-of-
rotation (ICR) kinematics of a skid-steered vehicle (Martinez et al. 2005; Mandow et al.
2007), whose three coefficients per MBC are *identified from the full model* at the design
speed and turn radius (:func:`identify_kinematics`, from the steady turning of
:func:`chs_ocp.control.trim.trim`: the traction, turning resistance and pig loads are all in them)::

    v_x   = alpha (VtR + VtL) / 2           # longitudinal slip:  alpha = 1 - i
    omega = (VtR - VtL) / (chi B)           # effective tread:    chi >= 1
    v_y   = d omega                         # ICR offset ahead of the centre [m]

    Xdot = v_x cos(theta) - v_y sin(theta),  Ydot = v_x sin(theta) + v_y cos(theta),
    thetadot = omega

The pigs and dollies follow from the MBC poses by the loop closure
(:func:`chs_ocp.physics.kinematics.link_geometry`), so dolly travel and the clearance of every MBC
footprint and pig bar are exact functions of the predicted poses. What the kinematics leave
out (the transient of the velocities, the pig loads away from the design point, terrain that
differs from the model file) is what the feedback of the receding horizon corrects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from chs_ocp.control.trim import TrimError, TrimOptions, trim
from chs_ocp.mine.clearance import body_outlines
from chs_ocp.physics.kinematics import link_geometry
from chs_ocp.physics.model import Model

__all__ = [
    "IdentificationError",
    "KinematicParams",
    "geometry_function",
    "identify_kinematics",
    "kinematic_rates",
    "kinematic_step",
    "parametric_kinematic_step",
]


class IdentificationError(ValueError):
    """The model has no steady turn at the design point of the kinematics."""


@dataclass(frozen=True)
class KinematicParams:
    """ICR kinematic coefficients of every MBC (tuples of length N).

    Attributes
    ----------
    alpha : tuple of float
        Forward speed per mean track speed, ``1 - i`` [-].
    chi : tuple of float
        Effective tread over the track centre distance B [-] (1: no lateral track slip).
    icr_offset : tuple of float
        Longitudinal position of the ICR ahead of the centre, ``v_y / omega`` [m].
    tread : tuple of float
        Track centre distance B of every MBC [m].
    """

    alpha: tuple[float, ...]
    chi: tuple[float, ...]
    icr_offset: tuple[float, ...]
    tread: tuple[float, ...]

    def __post_init__(self) -> None:
        n = len(self.tread)
        for name in ("alpha", "chi", "icr_offset"):
            values = getattr(self, name)
            if len(values) != n or not all(math.isfinite(v) for v in values):
                raise ValueError(f"KinematicParams.{name} must hold {n} finite numbers, "
                                 f"got {values!r}")
        if min(self.alpha) <= 0.0 or min(self.chi) <= 0.0 or min(self.tread) <= 0.0:
            raise ValueError("KinematicParams: alpha, chi and tread must be > 0")

    @property
    def n_mbc(self) -> int:
        """Number of MBCs N."""
        return len(self.tread)

    def coefficients(self) -> np.ndarray:
        """``[alpha_1..N, chi_1..N, icr_offset_1..N]`` (3N,): the parameters of
        :func:`parametric_kinematic_step`."""
        return np.array([*self.alpha, *self.chi, *self.icr_offset], dtype=float)

    def subset(self, mbcs) -> KinematicParams:
        """The coefficients of some MBCs (0-based indices, in that order)."""
        return KinematicParams(*(tuple(getattr(self, f)[i] for i in mbcs)
                                 for f in ("alpha", "chi", "icr_offset", "tread")))

    @classmethod
    def ideal(cls, model: Model) -> KinematicParams:
        """No slip: ``alpha = chi = 1``, ``icr_offset = 0`` (the textbook differential drive)."""
        n = model.n_mbc
        return cls((1.0,) * n, (1.0,) * n, (0.0,) * n,
                   tuple(m.tread for m in model.params.mbcs))

    def track_speeds(self, speed, curvature) -> np.ndarray:
        """Track speeds (…, 2N) that drive every MBC at ``speed`` on ``curvature`` (feed-forward).

        Parameters
        ----------
        speed : array_like, shape (…, N)
            Forward speed of each MBC [m/s].
        curvature : array_like, shape (…, N)
            Path curvature at each MBC [1/m].

        Returns
        -------
        numpy.ndarray, shape (…, 2N)
            ``[VtR_1, VtL_1, VtR_2, …]`` [m/s].
        """
        speed = np.asarray(speed, dtype=float)
        return self.tracks_for(speed, speed * np.asarray(curvature, dtype=float))

    def tracks_for(self, forward, yaw_rate) -> np.ndarray:
        """Track speeds (…, 2N) of a motion: the inverse of the ICR kinematics.

        Parameters
        ----------
        forward : array_like, shape (…, N)
            Forward speed ``v_x`` of each MBC [m/s].
        yaw_rate : array_like, shape (…, N)
            Yaw rate ``omega`` [rad/s].

        Returns
        -------
        numpy.ndarray, shape (…, 2N)
            ``[VtR_1, VtL_1, VtR_2, …]`` [m/s].
        """
        mean = np.asarray(forward, dtype=float) / np.array(self.alpha)
        half = 0.5 * np.array(self.chi) * np.array(self.tread) * np.asarray(yaw_rate, float)
        return np.stack([mean + half, mean - half], axis=-1).reshape(*mean.shape[:-1], -1)

    def sideslip(self, curvature) -> np.ndarray:
        """Heading of the velocity relative to the body in steady motion on ``curvature``.

        ``v_y = d omega`` makes the centre move at ``atan(d kappa)`` to the body axis, so an
        MBC following a path of heading ``psi`` is headed ``psi - atan(d kappa)`` [rad].

        Parameters
        ----------
        curvature : array_like, shape (…, N)
            Path curvature at each MBC [1/m].
        """
        return np.arctan(np.array(self.icr_offset) * np.asarray(curvature, dtype=float))


def identify_kinematics(model: Model, speed: float, radius: float) -> KinematicParams:
    """Identify the ICR coefficients from the model's steady turning (:func:`trim`).

    Parameters
    ----------
    model : Model
        The full model (nominal terrain: what the controller believes).
    speed : float
        Design path speed [m/s], > 0.
    radius : float
        Design turn radius [m] (the tightest turn of the path), finite, ``!= 0``. The
        longitudinal slip is taken from the same trim.

    Returns
    -------
    KinematicParams

    Raises
    ------
    IdentificationError
        If the model has no steady turn at that speed and radius (the trim fails).
    """
    if not (math.isfinite(radius) and radius != 0.0):
        raise ValueError(f"radius must be finite and non-zero [m], got {radius!r}")
    try:
        x, u = trim(model, speed, abs(radius), TrimOptions())
    except TrimError as exc:
        raise IdentificationError(f"cannot identify the NMPC kinematics at {speed} m/s on "
                                  f"a {abs(radius)} m radius: {exc}") from exc
    state = np.asarray(x)[: model.n_plant].reshape(model.n_mbc, 6)
    tracks = np.asarray(u).reshape(model.n_mbc, 2)
    tread = np.array([m.tread for m in model.params.mbcs])
    vx, vy, omega = state[:, 3], state[:, 4], state[:, 5]
    alpha = 2.0 * vx / tracks.sum(axis=1)
    chi = (tracks[:, 0] - tracks[:, 1]) / (tread * omega)
    return KinematicParams(tuple(alpha.tolist()), tuple(chi.tolist()),
                           tuple((vy / omega).tolist()), tuple(tread.tolist()))


def kinematic_rates(kin: KinematicParams, q, u):
    """Pose rates of every MBC (the module docstring's ICR kinematics).

    Parameters
    ----------
    kin : KinematicParams or _Coefficients
        Coefficients (numbers, or symbols: :func:`parametric_kinematic_step`).
    q : casadi.SX or MX, shape (3N,)
        Poses ``[X_1, Y_1, theta_1, X_2, …]`` [m, m, rad].
    u : casadi.SX or MX, shape (2N,)
        Track speeds ``[VtR_1, VtL_1, …]`` [m/s].

    Returns
    -------
    casadi.SX or MX, shape (3N,)
    """
    rates = []
    for i in range(len(kin.tread)):
        theta = q[3 * i + 2]
        right, left = u[2 * i], u[2 * i + 1]
        vx = kin.alpha[i] * 0.5 * (right + left)
        omega = (right - left) / (kin.chi[i] * kin.tread[i])
        vy = kin.icr_offset[i] * omega
        rates += [vx * ca.cos(theta) - vy * ca.sin(theta),
                  vx * ca.sin(theta) + vy * ca.cos(theta), omega]
    return ca.vertcat(*rates)


class _Coefficients(NamedTuple):
    """Coefficients as symbols (the fields of :class:`KinematicParams`)."""

    alpha: Any
    chi: Any
    icr_offset: Any
    tread: tuple[float, ...]


def _rk4(kin, q, u, dt: float, substeps: int):
    """The poses ``q`` after ``dt`` [s] of classical Runge-Kutta in ``substeps`` steps."""
    if not dt > 0.0 or substeps < 1:
        raise ValueError(f"dt must be > 0 and substeps >= 1, got {dt!r}, {substeps!r}")
    h = dt / substeps
    z = q
    for _ in range(substeps):
        k1 = kinematic_rates(kin, z, u)
        k2 = kinematic_rates(kin, z + 0.5 * h * k1, u)
        k3 = kinematic_rates(kin, z + 0.5 * h * k2, u)
        k4 = kinematic_rates(kin, z + h * k3, u)
        z = z + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return z


def kinematic_step(kin: KinematicParams, dt: float, substeps: int = 1) -> ca.Function:
    """One control period of the kinematics by classical Runge-Kutta (RK4).

    Parameters
    ----------
    kin : KinematicParams
        Coefficients.
    dt : float
        Period [s], > 0.
    substeps : int
        RK4 steps per period (the kinematics are not stiff: 1 is accurate to ~1e-6 m at
        0.2 s and 1 m/s).

    Returns
    -------
    casadi.Function
        ``kinematic_step(q, u) -> q_next``, SX, (3N), (2N) -> (3N).
    """
    q = ca.SX.sym("q", 3 * kin.n_mbc)
    u = ca.SX.sym("u", 2 * kin.n_mbc)
    return ca.Function("kinematic_step", [q, u], [_rk4(kin, q, u, dt, substeps)], ["q", "u"],
                       ["q_next"])


def parametric_kinematic_step(tread, dt: float, substeps: int = 1) -> ca.Function:
    """:func:`kinematic_step` with the coefficients an input: a program built on it takes
    other coefficients (a floor estimated online) without being built again.

    Parameters
    ----------
    tread : sequence of float
        Track centre distance B of every MBC [m] (N).
    dt : float
        Period [s], > 0.
    substeps : int
        RK4 steps per period.

    Returns
    -------
    casadi.Function
        ``kinematic_step(q, u, k) -> q_next``, SX, (3N), (2N), (3N) -> (3N); ``k`` is
        :meth:`KinematicParams.coefficients`.
    """
    n = len(tread)
    q = ca.SX.sym("q", 3 * n)
    u = ca.SX.sym("u", 2 * n)
    k = ca.SX.sym("k", 3 * n)
    kin = _Coefficients(k[:n], k[n : 2 * n], k[2 * n :], tuple(tread))
    return ca.Function("kinematic_step", [q, u, k], [_rk4(kin, q, u, dt, substeps)],
                       ["q", "u", "k"], ["q_next"])


def _state_of(q: ca.SX, n_mbc: int) -> ca.SX:
    """A 6N state vector with the poses of ``q`` (3N) and zero velocities."""
    return ca.vertcat(*[ca.vertcat(q[3 * i : 3 * i + 3], ca.SX.zeros(3)) for i in range(n_mbc)])


def geometry_function(model: Model) -> ca.Function:
    """Dolly positions and body outlines as functions of the MBC poses.

    Parameters
    ----------
    model : Model
        The train (body sizes, pig geometry, tail rail).

    Returns
    -------
    casadi.Function
        ``train_geometry(q) -> (e_D, corners)``: ``q`` (3N) poses; ``e_D`` (n_pig) the
        dolly positions on MBC 2..N (and the tail rail) [m]; ``corners`` (n_bodies, 8) the
        four corners ``[x1, y1, …, x4, y4]`` of every body (MBC footprints, then pig bars, in
        the order of :func:`chs_ocp.mine.clearance.clearance_names`), counter-clockwise [m].
    """
    params = model.params
    q = ca.SX.sym("q", 3 * params.n_mbc)
    rail = ca.DM(model.options.tail_rail)
    poses = [q[3 * i : 3 * i + 3] for i in range(params.n_mbc)] + [rail]
    e_d = [link_geometry(poses[j], poses[j + 1], params.mbcs[j].rear_pin_offset,
                         params.pig.length)["e_D"] for j in range(params.n_pig)]
    outlines = body_outlines(params, model.options.tail_rail, _state_of(q, params.n_mbc))
    corners = ca.vertcat(*[ca.horzcat(*[c for vertex in body for c in vertex])
                           for body in outlines])
    return ca.Function("train_geometry", [q], [ca.vertcat(*e_d), corners], ["q"],
                       ["e_D", "corners"])
