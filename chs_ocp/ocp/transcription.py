"""Transcriptions of a continuous-time optimal control problem: small, swappable strategies.

A transcription turns ``dz/dt = F(z, a)`` on ``[0, T]`` (``z`` the augmented state, ``a`` the
control, ``T`` possibly a decision variable) into equality constraints between node values on a
uniform grid of ``intervals`` intervals of length ``h = T / intervals``. It only adds the
dynamics ("defects"); the problem (objective, bounds, path and terminal constraints) is stated
once in :mod:`chs_ocp.ocp.problem` and is the same for every method. Both methods hold the control
constant on each interval.

The dynamics come as :class:`Dynamics`: the explicit ODE ``zdot = F(z, a)`` and, optionally,
the same dynamics as a semi-explicit DAE ``zdot = F(z, a, w)``, ``0 = G(z, a, w)`` with
algebraic variables ``w`` (:class:`SemiExplicitDAE`).

- :class:`MultipleShooting`: ``z_{k+1} = Phi(z_k, a_k, h)`` with ``Phi`` a CasADi integrator
  (fixed-step ``rk`` by default, or implicit ``collocation``) of the ODE over the interval.
- :class:`DirectCollocation`: Radau (or Legendre) collocation polynomials of a given degree on
  every interval, their coefficients from ``casadi.collocation_coeff``; of the ODE, or
  (``implicit=True``) of the DAE, with the algebraic variables at every collocation point.
  For the train the DAE form is the free-body equations ``A(x) w = b(x, V_t)`` with the
  accelerations and constraint forces ``w`` as variables: its derivatives do not go through
  the sparse solve of the explicit ``f``, so that the Hessian of the collocation equations is
  about 15 times cheaper to evaluate (3 MBCs: 84k against 1.25M operations per point).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class SemiExplicitDAE:
    """``zdot = rhs(z, a, w)``, ``0 = alg(z, a, w)`` with algebraic variables ``w``.

    Attributes
    ----------
    rhs : casadi.Function
        ``zdot = rhs(z, a, w)`` (SX).
    alg : casadi.Function
        Residual ``alg(z, a, w)`` (SX), as many rows as ``w``, solvable for ``w``.
    guess : casadi.Function
        ``w = guess(z, a)``: the algebraic variables of a state (initial values).
    path : (casadi.Function, numpy.ndarray, numpy.ndarray) or None
        ``(g, lower, upper)``: inequalities ``lower <= g(z, a, w) <= upper`` at every
        collocation point (e.g. the complementarity of a Coulomb law); ``alg`` may then have
        fewer rows than ``w``.
    """

    rhs: ca.Function
    alg: ca.Function
    guess: ca.Function
    path: tuple[ca.Function, np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True)
class Dynamics:
    """The dynamics handed to a transcription.

    Attributes
    ----------
    ode : casadi.Function
        ``zdot = ode(z, a)`` (SX, expandable).
    dae : SemiExplicitDAE or None
        The same dynamics in semi-explicit DAE form (for ``DirectCollocation(implicit=True)``).
    scale : numpy.ndarray or None, shape (nz,)
        Typical magnitudes of the state's rows: the solver works with ``z / scale`` and with
        the defects divided by ``scale`` (the collocation states too), so that states of very
        different sizes (e.g. a dolly bristle of a millimetre) are resolved alike.
    """

    ode: ca.Function
    dae: SemiExplicitDAE | None = None
    scale: np.ndarray | None = None

    def row_scale(self) -> np.ndarray:
        """``scale`` as a column, shape (nz, 1) (ones when there is none)."""
        if self.scale is None:
            return np.ones((self.ode.size1_in(0), 1))
        return np.asarray(self.scale, dtype=float).reshape(-1, 1)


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

    #: Multiple shooting integrates the explicit ODE.
    needs_dae = False

    def add_dynamics(self, opti: ca.Opti, dynamics: Dynamics, z: ca.MX, a: ca.MX, h) -> None:
        """Constrain ``z[:, k+1] = Phi(z[:, k], a[:, k], h)`` for every interval.

        Parameters
        ----------
        opti : casadi.Opti
            The problem being built.
        dynamics : Dynamics
            Its ``ode`` is integrated.
        z : casadi.MX, shape (nz, intervals + 1)
            Node states.
        a : casadi.MX, shape (na, intervals)
            Controls.
        h : casadi.MX or float
            Interval length [s].
        """
        f = dynamics.ode
        zs = ca.SX.sym("z", f.size1_in(0))
        az = ca.SX.sym("a", f.size1_in(1))
        hs = ca.SX.sym("h")
        dae = {"x": zs, "u": az, "p": hs, "ode": hs * f(zs, az)}
        phi = ca.integrator("phi", self.integrator, dae, 0.0, 1.0,
                            {"number_of_finite_elements": self.substeps})
        end = phi.map(self.intervals)(x0=z[:, :-1], u=a, p=ca.repmat(h, 1, self.intervals))
        opti.subject_to((z[:, 1:] - end["xf"]) / dynamics.row_scale() == 0)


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
    implicit : bool
        Collocate the semi-explicit DAE form of the dynamics (``Dynamics.dae``) instead of the
        ODE: the algebraic variables are decision variables at every collocation point.
    """

    intervals: int = 40
    degree: int = 3
    scheme: Literal["radau", "legendre"] = "radau"
    implicit: bool = False

    def __post_init__(self) -> None:
        _check_positive(self, "intervals", "degree")
        if self.scheme not in ("radau", "legendre"):
            raise ValueError(f"scheme must be 'radau' or 'legendre', got {self.scheme!r}")

    @property
    def needs_dae(self) -> bool:
        """Whether :meth:`add_dynamics` needs ``Dynamics.dae``."""
        return self.implicit

    def add_dynamics(self, opti: ca.Opti, dynamics: Dynamics, z: ca.MX, a: ca.MX, h) -> None:
        """Add collocation states and the collocation and continuity equations.

        Parameters are those of :meth:`MultipleShooting.add_dynamics`. The collocation states
        are initialized by linear interpolation of the node states' initial values, the
        algebraic variables from them and the controls' initial values (set the node guesses
        first).
        """
        nz, d, n = z.shape[0], self.degree, self.intervals
        tau = ca.collocation_points(d, self.scheme)
        c_mat, d_vec, _ = ca.collocation_coeff(tau)
        zc = opti.variable(nz, d * n)
        scale = dynamics.row_scale()
        opti.set_linear_scale(zc, np.tile(scale, (1, d * n)))
        guess = np.asarray(opti.debug.value(z, opti.initial())).reshape(nz, n + 1)
        weights = np.tile(np.asarray(tau), n)  # the node guesses interpolated linearly
        z_guess = (guess[:, np.repeat(np.arange(n), d)] * (1.0 - weights)
                   + guess[:, np.repeat(np.arange(1, n + 1), d)] * weights)
        opti.set_initial(zc, z_guess)
        controls = ca.repmat(a, d, 1).reshape((a.shape[0], d * n))
        if self.implicit:
            dae = dynamics.dae
            if dae is None:
                raise ValueError("DirectCollocation(implicit=True) needs the DAE form")
            wc = opti.variable(dae.alg.size1_in(2), d * n)
            a_guess = ca.repmat(opti.debug.value(a, opti.initial()), d, 1).reshape(
                (a.shape[0], d * n))
            opti.set_initial(wc, dae.guess.map(d * n)(z_guess, a_guess))
            opti.subject_to(dae.alg.map(d * n)(zc, controls, wc) == 0)
            if dae.path is not None:
                g, lower, upper = dae.path
                opti.subject_to(opti.bounded(np.tile(lower[:, None], (1, d * n)),
                                             g.map(d * n)(zc, controls, wc),
                                             np.tile(upper[:, None], (1, d * n))))
            rates = dae.rhs.map(d * n)(zc, controls, wc)
        else:
            rates = dynamics.ode.map(d * n)(zc, controls)
        for k in range(n):
            poly = ca.horzcat(z[:, k], zc[:, k * d : (k + 1) * d])
            opti.subject_to((ca.mtimes(poly, c_mat) - h * rates[:, k * d : (k + 1) * d]) / scale
                            == 0)
            opti.subject_to((z[:, k + 1] - ca.mtimes(poly, d_vec)) / scale == 0)


Transcription = MultipleShooting | DirectCollocation
"""Any transcription strategy."""


def _check_positive(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{type(obj).__name__}.{name} must be a positive integer, "
                             f"got {value!r}")
