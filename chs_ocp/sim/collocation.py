"""Radau IIA collocation of one element: the equations that the implicit transcriptions share.

On an element of length ``h`` that starts at ``z_0``, the polynomial of degree ``d`` through
``z_0`` and the collocation states ``z_1 .. z_d`` at the Radau points ``tau_1 .. tau_d``
(``tau_d = 1``) meets the dynamics at every collocation point and ends at its value at 1::

    sum_r C[r, j] z_r = h zdot_j     (j = 1 .. d),       z_end = sum_r D[r] z_r,

with ``C`` and ``D`` from ``casadi.collocation_coeff``. Radau IIA is L-stable (stiff modes are
damped, whatever ``h``) and of order ``2 d - 1``. The NMPC's dynamic prediction
(:mod:`chs_ocp.mpc.prediction`) and the floor estimation (:mod:`chs_ocp.estimate.problem`)
collocate the chain's free-body DAE (:mod:`chs_ocp.physics.free_body`) with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["Radau"]


@dataclass(frozen=True)
class Radau:
    """The Radau IIA scheme of ``degree`` collocation points (module docstring).

    Attributes
    ----------
    degree : int
        Collocation points per element, >= 1 (1: implicit Euler).
    tau : numpy.ndarray
        The points in ``(0, 1]``, shape (degree,).
    c : numpy.ndarray
        Slope coefficients, shape (degree + 1, degree).
    d : numpy.ndarray
        End-value coefficients, shape (degree + 1,).
    """

    degree: int
    tau: np.ndarray = field(init=False, repr=False)
    c: np.ndarray = field(init=False, repr=False)
    d: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.degree, bool) or not isinstance(self.degree, int) or self.degree < 1:
            raise ValueError(f"Radau: degree must be a positive integer, got {self.degree!r}")
        tau = np.asarray(ca.collocation_points(self.degree, "radau"), dtype=float).ravel()
        c_mat, d_vec, _ = ca.collocation_coeff(list(tau))
        object.__setattr__(self, "tau", tau)
        object.__setattr__(self, "c", np.array(c_mat))
        object.__setattr__(self, "d", np.array(d_vec).ravel())

    def equations(self, start, points: Sequence, rates: Sequence, h) -> tuple:
        """The element's collocation rows and its end value.

        Parameters
        ----------
        start : casadi.SX or casadi.MX
            ``z_0``, shape (n,).
        points : sequence of casadi.SX or casadi.MX
            ``z_1 .. z_d``, each (n,).
        rates : sequence of casadi.SX or casadi.MX
            ``zdot`` at every collocation point, each (n,).
        h : float or casadi.SX or casadi.MX
            Length of the element (in the units of the rates' time).

        Returns
        -------
        end : casadi.SX or casadi.MX
            ``z_end``, shape (n,).
        rows : list of casadi.SX or casadi.MX
            ``sum_r C[r, j] z_r - h zdot_j`` for ``j = 1 .. d``, each (n,).
        """
        if len(points) != self.degree or len(rates) != self.degree:
            raise ValueError(f"Radau({self.degree}): {len(points)} points and {len(rates)} "
                             f"rates given")
        nodes = [start, *points]
        rows = [sum(self.c[r, j] * nodes[r] for r in range(self.degree + 1)) - h * rates[j]
                for j in range(self.degree)]
        end = sum(self.d[r] * nodes[r] for r in range(self.degree + 1))
        return end, rows

    def interpolate(self, start: np.ndarray, end: np.ndarray) -> list[np.ndarray]:
        """Collocation states on the straight line from ``start`` to ``end`` (a first
        guess), each the shape of ``start``."""
        return [(1.0 - t) * np.asarray(start) + t * np.asarray(end) for t in self.tau]
