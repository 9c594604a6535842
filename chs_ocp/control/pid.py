"""PID path following: per MBC a track-speed difference from the heading and offset errors.

:class:`PIDController` sets ``dV_i = -(k_psi e_psi + k_y e_y + k_i int e_y dt)``,
``VtR = VtR_ff + dV/2``, ``VtL = VtL_ff - dV/2`` on the feed-forward of
:class:`chs_ocp.control.pathcontrol.PathController`. :func:`design_pid` places the three poles
of the kinematic loop ``e_y'' = V omega``, ``omega = dV / B`` at ``-p``; :func:`pid_transfer`
is the controller as a linear system (for :func:`chs_ocp.control.lincontrol.loop_margins`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np

from chs_ocp.control.pathcontrol import PathController, saturate
from chs_ocp.control.trim import Trim
from chs_ocp.physics.model import Model

__all__ = ["PIDController", "PIDGains", "design_pid", "pid_transfer"]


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
class PIDController(PathController):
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
        sat = saturate(u, self.max_track_speed)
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
