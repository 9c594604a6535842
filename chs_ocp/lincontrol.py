"""Classical path-following designs on the linear path-error model, run on the nonlinear plant.

Two controllers share the step protocol ``controller.step(t, x) -> u`` (also callable as
``u(t, x)``, the form :func:`chs_ocp.simulate.simulate` takes); both measure the path
coordinates of the global state (:func:`chs_ocp.linearize.frenet_state`), add a correction
to the trim track speeds (feedforward) and saturate every track speed at the limit:

- :class:`LQRController`: state feedback ``u = u* - K (z - z*)`` on the path-coordinate state
  without ``s_1`` (the along-track position, a pure output), ``K`` from ``control.lqr`` or,
  with a sample time, ``control.dlqr`` on the ZOH model (Bryson weights,
  :class:`LQRWeights`);
- :class:`PIDController`: per MBC a track-speed difference from the heading error and the
  lateral offset with integral action, ``dV_i = -(k_psi e_psi + k_y e_y + k_i int e_y dt)``,
  ``VtR = VtR* + dV/2``, ``VtL = VtL* - dV/2``. :func:`design_pid` places the three poles of
  the kinematic loop ``e_y'' = V omega``, ``omega = dV / B`` at ``-p``.

:func:`closed_loop` runs a controller on the nonlinear simulator from a perturbed trim and
:func:`path_metrics` reports what the NMPC reports: maximum and RMS lateral offset per MBC and
settling times. :func:`loop_margins` gives the loop-at-a-time gain and phase margins at the
plant inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np

from chs_ocp.linearize import discretize, frenet_state, path_error_model
from chs_ocp.model import Model
from chs_ocp.results import Result
from chs_ocp.simulate import SimOptions, simulate
from chs_ocp.trim import ReferencePath, Trim

__all__ = [
    "LQRController",
    "LQRWeights",
    "PIDController",
    "PIDGains",
    "closed_loop",
    "design_lqr",
    "design_pid",
    "loop_margins",
    "path_metrics",
    "perturbed_state",
    "pid_transfer",
    "reduced_path_model",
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
    spacing : float
        Acceptable error of the arc spacings ``ds_i`` [m].
    track_speed : float
        Acceptable track-speed correction [m/s].
    """

    lateral_offset: float = 0.05
    heading_error: float = math.radians(2.0)
    speed: float = 0.05
    lateral_speed: float = 0.05
    yaw_rate: float = 0.05
    spacing: float = 0.5
    track_speed: float = 0.2

    def scale(self, state: str) -> float:
        """Scale of a path-coordinate state name (``ey_2`` -> ``lateral_offset``)."""
        kind = state.rsplit("_", 1)[0]
        return {"ey": self.lateral_offset, "epsi": self.heading_error, "vx": self.speed,
                "vy": self.lateral_speed, "omega": self.yaw_rate, "ds": self.spacing}[kind]


def reduced_path_model(sys: control.StateSpace) -> control.StateSpace:
    """The path-error model without the along-track position ``s_1``.

    Parameters
    ----------
    sys : control.StateSpace
        :func:`chs_ocp.linearize.path_error_model` output.

    Returns
    -------
    control.StateSpace
        States ``ey_1, epsi_1, vx_1, vy_1, omega_1, ds_2, ...`` (6N - 1), all of them as
        outputs.

    Raises
    ------
    ValueError
        If ``s_1`` enters the dynamics (its column of A must vanish).
    """
    k = sys.state_labels.index("s_1")
    a = np.asarray(sys.A)
    if np.max(np.abs(a[:, k])) > 1e-9 * max(1.0, np.max(np.abs(a))):
        raise ValueError("s_1 enters the dynamics: not a path-error model about a trim")
    keep = [i for i in range(a.shape[0]) if i != k]
    names = [sys.state_labels[i] for i in keep]
    return control.ss(a[np.ix_(keep, keep)], np.asarray(sys.B)[keep], np.eye(len(keep)),
                      np.zeros((len(keep), sys.ninputs)), states=names,
                      inputs=sys.input_labels, outputs=names, name=f"{sys.name}_reduced")


def _saturate(u: np.ndarray, limit: float) -> np.ndarray:
    """Track speeds clipped to ``[-limit, limit]`` [m/s]."""
    return np.clip(u, -limit, limit)


@dataclass(frozen=True)
class LQRController:
    """State feedback on the path coordinates: ``u = sat(u* - K (z - z*))``.

    Attributes
    ----------
    model : Model
        Plant model (its N).
    trim : Trim
        Operating point and reference path.
    gain : numpy.ndarray, shape (2N, 6N - 1)
        ``K`` on the states of :func:`reduced_path_model`.
    max_track_speed : float
        Saturation of every track speed [m/s].
    """

    model: Model
    trim: Trim
    gain: np.ndarray
    max_track_speed: float
    _z_trim: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_z_trim", self.coordinates(self.trim.x))

    def coordinates(self, x) -> np.ndarray:
        """Reduced path-coordinate state (6N - 1,) of a global state (6N,)."""
        return frenet_state(self.model, self.trim.path, x)[1:]

    def step(self, t: float, x) -> np.ndarray:
        """Track speeds (2N,) [m/s] for the state ``x`` (6N,) at time ``t`` [s]."""
        dz = self.coordinates(x) - self._z_trim
        return _saturate(self.trim.u - self.gain @ dz, self.max_track_speed)

    __call__ = step

    def transfer(self) -> control.StateSpace:
        """The static gain as a system from the reduced states to the inputs (``u = -K z``)."""
        return control.ss(np.zeros((0, 0)), np.zeros((0, self.gain.shape[1])),
                          np.zeros((self.gain.shape[0], 0)), self.gain)


def design_lqr(
    model: Model,
    trim: Trim,
    weights: LQRWeights | None = None,
    dt: float | None = None,
    max_track_speed: float = 1.5,
) -> tuple[LQRController, control.StateSpace]:
    """LQR on the reduced path-error model about a trim.

    Parameters
    ----------
    model : Model
        Plant model.
    trim : Trim
        Operating point (straight or turning).
    weights : LQRWeights, optional
        Bryson scales.
    dt : float, optional
        Sample time [s]: ``control.dlqr`` on the ZOH model; None: ``control.lqr``.
    max_track_speed : float
        Saturation [m/s].

    Returns
    -------
    controller : LQRController
    plant : control.StateSpace
        The reduced continuous-time path-error model it was designed on.
    """
    w = weights or LQRWeights()
    plant = reduced_path_model(path_error_model(model, trim))
    q = np.diag([1.0 / w.scale(name) ** 2 for name in plant.state_labels])
    r = np.eye(plant.ninputs) / w.track_speed**2
    gain = control.lqr(plant, q, r)[0] if dt is None else control.dlqr(
        discretize(plant, dt), q, r)[0]
    return LQRController(model, trim, np.asarray(gain), max_track_speed), plant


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
class PIDController:
    """Per-MBC PI(D) heading-and-offset controller (stateful: the integrals).

    Attributes
    ----------
    model : Model
        Plant model.
    trim : Trim
        Operating point and reference path.
    gains : tuple of PIDGains
        One per MBC (:func:`design_pid`).
    max_track_speed : float
        Saturation [m/s]; the integral is frozen while an MBC's tracks saturate
        (anti-windup by conditional integration).
    """

    model: Model
    trim: Trim
    gains: tuple[PIDGains, ...]
    max_track_speed: float = 1.5
    _integral: np.ndarray = field(init=False, repr=False)
    _last: tuple[float, np.ndarray] | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Zero the integrals."""
        self._integral = np.zeros(self.model.n_mbc)
        self._last = None

    def step(self, t: float, x) -> np.ndarray:
        """Track speeds (2N,) [m/s] for the state ``x`` (6N,) at time ``t`` [s]."""
        z = frenet_state(self.model, self.trim.path, x)
        e_y = z[1::6]
        e_psi = z[2::6] + self.trim.sideslip  # deviation from the trim heading error
        if self._last is not None:
            t_last, unsaturated = self._last
            self._integral += unsaturated * e_y * (t - t_last)
        k_psi, k_y, k_i = (np.array([getattr(g, a) for g in self.gains])
                           for a in ("heading", "offset", "integral"))
        diff = -(k_psi * e_psi + k_y * e_y + k_i * self._integral)
        u = self.trim.u + np.ravel(np.column_stack([0.5 * diff, -0.5 * diff]))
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


def perturbed_state(model: Model, trim: Trim, offset: float, heading: float) -> np.ndarray:
    """The trim state with every MBC moved left of the path and turned.

    Parameters
    ----------
    model : Model
        The model.
    trim : Trim
        Operating point and reference path.
    offset : float
        Added lateral offset [m] (left positive).
    heading : float
        Added heading error [rad].

    Returns
    -------
    numpy.ndarray, shape (6N,)
        Global state, body velocities of the trim.
    """
    x = np.array(trim.x, dtype=float)
    path: ReferencePath = trim.path
    for j in range(model.n_mbc):
        s, e_y, e_psi = (float(v) for v in path.coordinates(*x[6 * j : 6 * j + 3]))
        x[6 * j : 6 * j + 3] = [float(v) for v in path.pose(s, e_y + offset, e_psi + heading)]
    return x


def path_metrics(result: Result, model: Model, path: ReferencePath, band: float = 0.03) -> dict:
    """Path-following metrics of a run (the ones the NMPC reports).

    Parameters
    ----------
    result : Result
        A simulation of ``model``.
    model : Model
        Its model.
    path : ReferencePath
        Reference line or circle.
    band : float
        Settling band of the lateral offset [m].

    Returns
    -------
    dict
        Lists per MBC: ``max_lateral_offset_m``, ``rms_lateral_offset_m``,
        ``final_lateral_offset_m``, ``max_heading_error_deg``, ``settling_time_s`` (after
        which ``|e_y| <= band`` to the end; None if never); scalars ``max_track_speed_m_s``
        and ``success``.
    """
    z = np.array([frenet_state(model, path, x) for x in result.x])
    e_y, e_psi = z[:, 1::6], z[:, 2::6]
    settle = []
    for col in e_y.T:
        outside = np.nonzero(np.abs(col) > band)[0]
        if outside.size == 0:
            settle.append(0.0)
        elif outside[-1] == col.size - 1:
            settle.append(None)
        else:
            settle.append(float(result.t[outside[-1] + 1]))
    return {
        "max_lateral_offset_m": np.max(np.abs(e_y), axis=0).tolist(),
        "rms_lateral_offset_m": np.sqrt(np.mean(e_y**2, axis=0)).tolist(),
        "final_lateral_offset_m": e_y[-1].tolist(),
        "max_heading_error_deg": np.degrees(np.max(np.abs(e_psi), axis=0)).tolist(),
        "settling_time_s": settle,
        "settling_band_m": band,
        "max_track_speed_m_s": float(np.max(np.abs(result.u))),
        "success": bool(result.success),
    }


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
        Settling band [m] of :func:`path_metrics`.

    Returns
    -------
    Result
        The simulation, with ``ey_i`` and ``epsi_i`` added to its outputs and
        :func:`path_metrics` as its ``metrics``.
    """
    if hasattr(controller, "reset"):
        controller.reset()
    x0 = perturbed_state(model, trim, offset, heading)
    res = simulate(model, x0, controller, t_final, dt=dt,
                   options=SimOptions(reltol=1e-6, abstol=1e-8))
    z = np.array([frenet_state(model, trim.path, x) for x in res.x])
    for i in range(model.n_mbc):
        res.outputs[f"ey_{i + 1}"] = z[:, 6 * i + 1]
        res.outputs[f"epsi_{i + 1}"] = z[:, 6 * i + 2]
    res.metrics = path_metrics(res, model, trim.path, band)
    return res
