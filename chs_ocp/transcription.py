"""Transcriptions of a continuous-time optimal control problem: small, swappable strategies.

A transcription turns ``dz/dt = F(z, a)`` on ``[0, T]`` (``z`` the augmented state, ``a`` the
control, ``T`` possibly a decision variable) into equality constraints between node values on a
uniform grid of ``intervals`` intervals of length ``h = T / intervals``. It only adds the
dynamics ("defects"); the problem (objective, bounds, path and terminal constraints) is stated
once in :mod:`chs_ocp.ocp` and is the same for every method. Both methods hold the control
constant on each interval.

- :class:`MultipleShooting`: ``z_{k+1} = Phi(z_k, a_k, h)`` with ``Phi`` a CasADi integrator
  (fixed-step ``rk`` by default, or implicit ``collocation``) over the interval.
- :class:`DirectCollocation`: Radau (or Legendre) collocation polynomials of a given degree on
  every interval, their coefficients from ``casadi.collocation_coeff``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import casadi as ca


@dataclass(frozen=True)
class MultipleShooting:
    """Multiple shooting with a CasADi integrator per interval.

    Attributes
    ----------
    intervals : int
        Number of control intervals on ``[0, T]``.
    substeps : int
        Integrator steps per interval.
    integrator : {"rk", "collocation"}
        CasADi integrator plugin: explicit RK4 (``rk``) or implicit Radau collocation.
    """

    intervals: int = 40
    substeps: int = 4
    integrator: Literal["rk", "collocation"] = "rk"

    def __post_init__(self) -> None:
        _check_positive(self, "intervals", "substeps")
        if self.integrator not in ("rk", "collocation"):
            raise ValueError(f"integrator must be 'rk' or 'collocation', got {self.integrator!r}")

    def add_dynamics(self, opti: ca.Opti, f: ca.Function, z: ca.MX, a: ca.MX, h) -> None:
        """Constrain ``z[:, k+1] = Phi(z[:, k], a[:, k], h)`` for every interval.

        Parameters
        ----------
        opti : casadi.Opti
            The problem being built.
        f : casadi.Function
            ``zdot = f(z, a)`` (SX, expandable).
        z : casadi.MX, shape (nz, intervals + 1)
            Node states.
        a : casadi.MX, shape (na, intervals)
            Controls.
        h : casadi.MX or float
            Interval length [s].
        """
        zs = ca.SX.sym("z", f.size1_in(0))
        az = ca.SX.sym("a", f.size1_in(1))
        hs = ca.SX.sym("h")
        dae = {"x": zs, "u": az, "p": hs, "ode": hs * f(zs, az)}
        phi = ca.integrator("phi", self.integrator, dae, 0.0, 1.0,
                            {"number_of_finite_elements": self.substeps})
        end = phi.map(self.intervals)(x0=z[:, :-1], u=a, p=ca.repmat(h, 1, self.intervals))
        opti.subject_to(z[:, 1:] == end["xf"])


@dataclass(frozen=True)
class DirectCollocation:
    """Direct collocation with polynomials of degree ``degree`` on every interval.

    Attributes
    ----------
    intervals : int
        Number of control intervals on ``[0, T]``.
    degree : int
        Degree of the collocation polynomials (collocation points per interval).
    scheme : {"radau", "legendre"}
        Collocation points (``casadi.collocation_points``).
    """

    intervals: int = 40
    degree: int = 3
    scheme: Literal["radau", "legendre"] = "radau"

    def __post_init__(self) -> None:
        _check_positive(self, "intervals", "degree")
        if self.scheme not in ("radau", "legendre"):
            raise ValueError(f"scheme must be 'radau' or 'legendre', got {self.scheme!r}")

    def add_dynamics(self, opti: ca.Opti, f: ca.Function, z: ca.MX, a: ca.MX, h) -> None:
        """Add collocation states and the collocation and continuity equations.

        Parameters are those of :meth:`MultipleShooting.add_dynamics`. The collocation states
        are initialized from the node states' initial values (set the node guesses first).
        """
        nz, d, n = z.shape[0], self.degree, self.intervals
        c_mat, d_vec, _ = ca.collocation_coeff(ca.collocation_points(d, self.scheme))
        zc = opti.variable(nz, d * n)
        guess = opti.debug.value(z, opti.initial())
        for k in range(n):
            opti.set_initial(zc[:, k * d : (k + 1) * d], ca.repmat(guess[:, k], 1, d))
        fmap = f.map(d * n)
        rates = fmap(zc, ca.repmat(a, d, 1).reshape((a.shape[0], d * n)))
        for k in range(n):
            poly = ca.horzcat(z[:, k], zc[:, k * d : (k + 1) * d])
            opti.subject_to(ca.mtimes(poly, c_mat) == h * rates[:, k * d : (k + 1) * d])
            opti.subject_to(z[:, k + 1] == ca.mtimes(poly, d_vec))


Transcription = MultipleShooting | DirectCollocation
"""Any transcription strategy."""


def _check_positive(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{type(obj).__name__}.{name} must be a positive integer, "
                             f"got {value!r}")
