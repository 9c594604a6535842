"""Classical path-following designs on the linear path-error model, run on the nonlinear plant.

Two controllers share the step protocol ``controller.step(t, x) -> u`` (also callable as
``u(t, x)``, the form :func:`chs_ocp.sim.simulate.simulate` takes). Both follow a *reference*:
the line or circle of their design trim, or any mine path (:class:`chs_ocp.mine.path.Path`). Every
control step projects each MBC centre on it (:class:`chs_ocp.control.pathfollow.PathTracker`:
lateral
offset, heading error, and the curvature ``kappa_i`` at its progress, continued from the
previous step) and adds a feedback correction to a curvature feed-forward: per MBC the trim
track speeds plus the kinematic change of the track-speed difference to yaw at ``V kappa_i``,
``VtR_i, VtL_i = u*_i +- (V kappa_i - Omega*) B_i / 2``. Every track speed is saturated.

- :class:`LQRController`: state feedback ``u = u_ff - K (z - z_ref)`` on the measured
  coordinates of :func:`feedback_model` (per MBC ``e_y, e_psi, v_x, v_y, omega``, and the
  dolly position ``e_D_i`` carried by MBC i >= 2), ``z_ref`` the trim's with the yaw rates
  ``V kappa_i``; ``K`` from ``control.lqr`` or, with a sample time, ``control.dlqr`` on the
  ZOH model (Bryson weights, :class:`LQRWeights`).
- :class:`PIDController`: per MBC a track-speed difference from the heading error and the
  lateral offset with integral action, ``dV_i = -(k_psi e_psi + k_y e_y + k_i int e_y dt)``,
  ``VtR = VtR_ff + dV/2``, ``VtL = VtL_ff - dV/2``. :func:`design_pid` places the three
  poles of the kinematic loop ``e_y'' = V omega``, ``omega = dV / B`` at ``-p``.

Design model: free dollies. The smoothed dolly friction ``mu (|N| + W) sign_eps(v_D)`` is,
linearized at the trim's ``v_D = 0``, a viscous damper of slope ``mu (|N| + W) / eps_D``
(about 3e7 N s/m with ``smoothing.dolly_velocity`` = 1e-4 m/s): the linear train has its
dollies locked, and an LQR designed on it pushes and pulls the MBCs through the pigs (it
commands MBC 3 ahead at 1 m/s against MBC 2 in a 25 m turn). On the nonlinear plant the
dollies slide as soon as that force passes their Coulomb capacity ``mu (|N| + W)`` (about
3 kN), and a dolly runs into its travel limit within two seconds. :func:`feedback_model`
therefore linearizes the model with the dolly friction removed (``dolly.friction`` and
``dolly.end_zone_friction`` = 0; the trim is the same, a dolly at rest carries no friction)
and weights the dolly positions: the design regulates the spacing with the tracks, which
the plant can do, and treats the friction as a disturbance.

:func:`closed_loop` runs a controller on the nonlinear simulator from a perturbed trim;
:func:`chs_ocp.control.pathfollow.follow_path` along a mine path; both report
:func:`chs_ocp.control.pathfollow.path_metrics`. :func:`loop_margins` gives the loop-at-a-time gain
and phase margins at the plant inputs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import control
import numpy as np

from chs_ocp.control.linearize import discretize, path_error_model
from chs_ocp.control.pathfollow import (
    PathErrors,
    PathTracker,
    Reference,
    offset_state,
    run_closed_loop,
)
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
    "feedback_model",
    "free_dolly_model",
    "loop_margins",
    "pid_transfer",
]


@dataclass(frozen=True)
class LQRWeights:
    """Bryson's-rule scales of the LQR: ``Q = diag(1/scale^2)``, ``R = I / track_speed^2``.

    Parameters
    ----------
    lateral_offset : float
        Acceptable ``e_y`` [m].
    heading_error : float
        Acceptable ``e_psi`` [rad].
    speed : float
        Acceptable error of ``v_x`` [m/s].
    lateral_speed : float
        Acceptable error of ``v_y`` [m/s].
    yaw_rate : float
        Acceptable error of ``omega`` [rad/s].
    dolly : float
        Acceptable error of the dolly positions ``e_D_i`` [m].
    track_speed : float
        Acceptable track-speed correction [m/s].
    """

    lateral_offset: float = 0.05
    heading_error: float = math.radians(2.0)
    speed: float = 0.05
    lateral_speed: float = 0.05
    yaw_rate: float = 0.05
    dolly: float = 0.5
    track_speed: float = 0.2

    def scale(self, state: str) -> float:
        """Scale of a feedback-coordinate name (``ey_2`` -> ``lateral_offset``)."""
        kind = state.rsplit("_", 1)[0]
        return {"ey": self.lateral_offset, "epsi": self.heading_error, "vx": self.speed,
                "vy": self.lateral_speed, "omega": self.yaw_rate, "e_D": self.dolly}[kind]


def free_dolly_model(model: Model) -> Model:
    """The model with frictionless dollies (``dolly.friction = dolly.end_zone_friction = 0``).

    The design model of :func:`feedback_model` (see the module docstring).
    """
    params = model.params
    dolly = dataclasses.replace(params.dolly, friction=0.0, end_zone_friction=0.0)
    return dataclasses.replace(model, params=dataclasses.replace(params, dolly=dolly))


def feedback_names(n_mbc: int) -> list[str]:
    """Feedback coordinates ``ey_1, epsi_1, vx_1, vy_1, omega_1, e_D_2, ey_2, ...``."""
    return [name for i in range(1, n_mbc + 1)
            for name in ([f"e_D_{i}"] if i > 1 else []) + [
                f"{k}_{i}" for k in ("ey", "epsi", "vx", "vy", "omega")]]


def feedback_model(model: Model, trim: Trim, free_dollies: bool = True) -> control.StateSpace:
    """Linear model about a trim in the coordinates the controllers measure.

    The path-error model (:func:`chs_ocp.control.linearize.path_error_model`) without the
    along-track position ``s_1`` (a pure output about a trim: its column of A vanishes), with
    every arc spacing ``ds_i`` replaced by the dolly position ``e_D_i`` on MBC i (a change of
    coordinates ``z' = T z``, ``T`` the exact Jacobian of ``e_D`` in path coordinates; on a
    circle ``e_D`` also depends on the lateral and heading errors).

    Parameters
    ----------
    model : Model
        Plant model.
    trim : Trim
        Operating point.
    free_dollies : bool
        Linearize :func:`free_dolly_model` (default; see the module docstring) instead of
        ``model`` itself.

    Returns
    -------
    control.StateSpace
        States :func:`feedback_names` (6N - 1), all of them outputs; inputs the track speeds.

    Raises
    ------
    ValueError
        If ``s_1`` enters the dynamics (not a trim).
    """
    design = free_dolly_model(model) if free_dollies else model
    n = model.n_mbc
    dollies = [f"e_D_{i}" for i in range(2, n + 1)]
    sys = path_error_model(design, trim, outputs=dollies)
    a = np.asarray(sys.A)
    if np.max(np.abs(a[:, 0])) > 1e-9 * max(1.0, np.max(np.abs(a))):
        raise ValueError("s_1 enters the dynamics: not a path-error model about a trim")
    t = np.eye(model.nx)
    for k in range(n - 1):
        t[6 * (k + 1)] = np.asarray(sys.C)[k]
    t = t[1:, 1:]
    a_new = t @ a[1:, 1:] @ np.linalg.inv(t)
    names = feedback_names(n)
    return control.ss(a_new, t @ np.asarray(sys.B)[1:], np.eye(len(names)),
                      np.zeros((len(names), model.nu)), states=names, inputs=sys.input_labels,
                      outputs=names, name=f"{sys.name}_feedback")


def _saturate(u: np.ndarray, limit: float) -> np.ndarray:
    """Track speeds clipped to ``[-limit, limit]`` [m/s]."""
    return np.clip(u, -limit, limit)


@dataclass
class _PathController:
    """Reference tracking and curvature feed-forward shared by the two controllers.

    Attributes
    ----------
    model : Model
        Plant model.
    trim : Trim
        Design operating point (speed, track speeds, side-slip).
    max_track_speed : float
        Saturation of every track speed [m/s].
    reference : Path or ReferencePath, optional
        The path followed; default the trim's line or circle.
    """

    model: Model
    trim: Trim
    max_track_speed: float
    reference: Reference | None = None
    _tracker: PathTracker = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.reference is None:
            self.reference = self.trim.path
        self._tracker = PathTracker(self.model, self.reference)
        self._treads = np.array([m.tread for m in self.model.params.mbcs])

    def reset(self) -> None:
        """Forget the progress along the reference (the next step projects globally)."""
        self._tracker.reset()

    def _errors(self, x) -> tuple[PathErrors, np.ndarray, np.ndarray]:
        """Path errors, feed-forward track speeds (2N,) and reference yaw rates (N,)."""
        e = self._tracker.errors(x)
        omega = self.trim.speed * e.curvature
        half = 0.5 * (omega - self.trim.x[5::6]) * self._treads
        return e, self.trim.u + np.ravel(np.column_stack([half, -half])), omega


@dataclass
class LQRController(_PathController):
    """State feedback on the measured coordinates: ``u = sat(u_ff - K (z - z_ref))``.

    Attributes
    ----------
    gain : numpy.ndarray, shape (2N, 6N - 1)
        ``K`` on the states of :func:`feedback_model` (passed after ``max_track_speed``).
    """

    gain: np.ndarray = field(kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        trim_errors = PathTracker(self.model, self.trim.path).errors(self.trim.x)
        self._z_trim = self.coordinates(self.trim.x, trim_errors)
        self._omega_rows = [k for k, name in enumerate(feedback_names(self.model.n_mbc))
                            if name.startswith("omega_")]

    def coordinates(self, x, errors: PathErrors) -> np.ndarray:
        """Feedback coordinates (6N - 1,) of a state (6N,) with its path errors."""
        state = np.asarray(x, dtype=float).reshape(self.model.n_mbc, 6)
        e_d = np.asarray(self.model.functions().reach(state.ravel())[1], dtype=float).ravel()
        rows = np.column_stack([errors.lateral, errors.heading_err, state[:, 3:]])
        return np.concatenate([[*([e_d[i - 1]] if i else []), *rows[i]]
                               for i in range(self.model.n_mbc)])

    def step(self, t: float, x) -> np.ndarray:
        """Track speeds (2N,) [m/s] for the state ``x`` (6N,) at time ``t`` [s]."""
        e, u_ff, omega = self._errors(x)
        z_ref = self._z_trim.copy()
        z_ref[self._omega_rows] = omega
        return _saturate(u_ff - self.gain @ (self.coordinates(x, e) - z_ref),
                         self.max_track_speed)

    __call__ = step

    def transfer(self) -> control.StateSpace:
        """The static gain as a system from the feedback coordinates to the inputs."""
        return control.ss(np.zeros((0, 0)), np.zeros((0, self.gain.shape[1])),
                          np.zeros((self.gain.shape[0], 0)), self.gain)


def design_lqr(
    model: Model,
    trim: Trim,
    weights: LQRWeights | None = None,
    dt: float | None = None,
    max_track_speed: float = 1.5,
    reference: Reference | None = None,
    free_dollies: bool = True,
) -> tuple[LQRController, control.StateSpace]:
    """LQR on :func:`feedback_model` about a trim.

    Parameters
    ----------
    model : Model
        Plant model.
    trim : Trim
        Design operating point (straight or turning).
    weights : LQRWeights, optional
        Bryson scales.
    dt : float, optional
        Sample time [s]: ``control.dlqr`` on the ZOH model; None: ``control.lqr``.
    max_track_speed : float
        Saturation [m/s].
    reference : Path or ReferencePath, optional
        The path to follow (default the trim's line or circle).
    free_dollies : bool
        Design on the frictionless-dolly model (default; see the module docstring).

    Returns
    -------
    controller : LQRController
    plant : control.StateSpace
        The continuous-time model it was designed on.
    """
    w = weights or LQRWeights()
    plant = feedback_model(model, trim, free_dollies)
    q = np.diag([1.0 / w.scale(name) ** 2 for name in plant.state_labels])
    r = np.eye(plant.ninputs) / w.track_speed**2
    gain = control.lqr(plant, q, r)[0] if dt is None else control.dlqr(
        discretize(plant, dt), q, r)[0]
    return LQRController(model, trim, max_track_speed, reference, gain=np.asarray(gain)), plant


@dataclass(frozen=True)
class PIDGains:
    """Gains of the per-MBC heading-and-offset controller.

    Parameters
    ----------
    heading : float
        ``k_psi`` [m/s per rad] on the heading error.
    offset : float
        ``k_y`` [m/s per m] on the lateral offset.
    integral : float
        ``k_i`` [m/s per m s] on the integral of the lateral offset.
    """

    heading: float
    offset: float
    integral: float


def design_pid(model: Model, trim: Trim, pole: float = 0.3) -> tuple[PIDGains, ...]:
    """Gains per MBC placing the poles of the kinematic loop at ``-pole`` (triple).

    With ``e_y' = V e_psi``, ``e_psi' = dV / B`` and ``dV = -(k_psi e_psi + k_y e_y +
    k_i int e_y)`` the characteristic polynomial is ``s^3 + (k_psi/B) s^2 + (V k_y/B) s +
    V k_i/B = (s + p)^3``.

    Parameters
    ----------
    model : Model
        Plant model (treads ``B``).
    trim : Trim
        Operating point (its speed ``V``).
    pole : float
        ``p`` [rad/s].

    Returns
    -------
    tuple of PIDGains
        One per MBC.
    """
    v = abs(trim.speed)
    return tuple(PIDGains(heading=3 * pole * m.tread, offset=3 * pole**2 * m.tread / v,
                          integral=pole**3 * m.tread / v) for m in model.params.mbcs)


@dataclass
class PIDController(_PathController):
    """Per-MBC PI(D) heading-and-offset controller (stateful: the integrals).

    The integral of an MBC is frozen while its tracks saturate (anti-windup by conditional
    integration).

    Attributes
    ----------
    gains : tuple of PIDGains
        One per MBC (:func:`design_pid`; passed after ``max_track_speed``).
    """

    gains: tuple[PIDGains, ...] = field(kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        self._k = {a: np.array([getattr(g, a) for g in self.gains])
                   for a in ("heading", "offset", "integral")}
        self.reset()

    def reset(self) -> None:
        """Zero the integrals and forget the progress along the reference."""
        super().reset()
        self._integral = np.zeros(self.model.n_mbc)
        self._last: tuple[float, np.ndarray] | None = None

    def step(self, t: float, x) -> np.ndarray:
        """Track speeds (2N,) [m/s] for the state ``x`` (6N,) at time ``t`` [s]."""
        e, u_ff, _ = self._errors(x)
        e_psi = e.heading_err + self.trim.sideslip  # deviation from the trim heading error
        if self._last is not None:
            t_last, unsaturated = self._last
            self._integral += unsaturated * e.lateral * (t - t_last)
        k = self._k
        diff = -(k["heading"] * e_psi + k["offset"] * e.lateral + k["integral"] * self._integral)
        u = u_ff + np.ravel(np.column_stack([0.5 * diff, -0.5 * diff]))
        sat = _saturate(u, self.max_track_speed)
        self._last = (t, np.all((sat == u).reshape(-1, 2), axis=1).astype(float))
        return sat

    __call__ = step


def pid_transfer(gains: tuple[PIDGains, ...]) -> control.StateSpace:
    """The PID controllers as one system from ``(ey_i, epsi_i)`` to the track speeds.

    Parameters
    ----------
    gains : tuple of PIDGains
        One per MBC.

    Returns
    -------
    control.StateSpace
        Inputs ``ey_1, epsi_1, ey_2, ...`` (2N), outputs the track-speed corrections with
        the sign convention ``u = -K(s) y`` (2N), states the integrals (N).
    """
    n = len(gains)
    a, b = np.zeros((n, n)), np.zeros((n, 2 * n))
    c, d = np.zeros((2 * n, n)), np.zeros((2 * n, 2 * n))
    for i, g in enumerate(gains):
        b[i, 2 * i] = 1.0
        split = np.array([0.5, -0.5])
        c[2 * i : 2 * i + 2, i] = split * g.integral
        d[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = np.outer(split, [g.offset, g.heading])
    return control.ss(a, b, c, d)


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
