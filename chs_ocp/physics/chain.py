"""Dynamics of the MBC-Pig-Dolly chain for any number of MBCs (eqs. 4.30-4.51, sec. 4.4).

Sketch (N = 3, travel to the right; ``tail = true`` adds pig 3 and dolly 4 on a fixed rail)::

     (tail rail)      Pig 3      MBC 3        Pig 2        MBC 2        Pig 1        MBC 1
   ====D====-=-=-=-=-=-=-=-=-[ D    o ]-=-=-=-=-=-=-=-[ D    o ]-=-=-=-=-=-=-=-[      o ]  -->
       `- dolly 4               |    `- rear pin of MBC 3                           `- pin
                                `- dolly 3 (slides on MBC 3)

The state holds only the 6N MBC values; pig angles and dolly positions follow from the poses
(:mod:`chs_ocp.physics.kinematics`). The free-body equations of every body form one sparse
linear system in the accelerations and constraint forces (:mod:`chs_ocp.physics.chain_system`),
whose friction terms are those of :mod:`chs_ocp.physics.dolly`; :func:`build_chain` turns them
into the chain's named CasADi functions (names: :mod:`chs_ocp.physics.chain_names`).

The sign problem (end of sec. 4.3): friction depends on ``|N|``. The smoothed model solves the
equations with a smooth ``|N|`` by a fixed number of Newton steps; the exact oracle
(:func:`exact_accelerations`) enumerates the 2^(N-1) sign patterns as the seed does.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from chs_ocp.config.params import ModelParams
from chs_ocp.physics.chain_names import (
    LINK_FORCE_NAMES,
    input_names,
    output_names,
    state_names,
)
from chs_ocp.physics.chain_system import ChainOptions, ChainSystem
from chs_ocp.physics.dolly import END_ZONE_DECAY, end_zone_friction, pin_loads

__all__ = [
    "END_ZONE_DECAY",
    "LINK_FORCE_NAMES",
    "ChainFunctions",
    "ChainOptions",
    "build_chain",
    "end_zone_friction",
    "exact_accelerations",
    "input_names",
    "output_names",
    "pin_loads",
    "state_names",
]


@dataclass(frozen=True)
class ChainFunctions:
    """The built functions of a chain (see :func:`build_chain`).

    Attributes
    ----------
    dynamics : casadi.Function
        ``xdot = dynamics(x, u)``.
    outputs : casadi.Function
        ``outputs(x, u)`` with the named outputs of :func:`output_names`.
    system : casadi.Function
        ``(A, b) = system(x, u, s, r)``: the linear system in the unknowns for the
        linearization ``|N_k| = s_k N_k + r_k``; the exact oracle uses it with ``r = 0``.
    reach : casadi.Function
        ``reach(x)``: ``|b|/L`` of every link (>= 1: out of reach) and ``e_D`` of every dolly.
    extra_rates : casadi.Function
        ``rates = extra_rates(x, u, r)``: rates of the relaxed formulation's extra states with
        the bristle capacities at ``|N_k| = r_k`` (:mod:`chs_ocp.physics.relaxed`; the
        ``dynamics`` take ``r`` from their own solve); no rows for the seed's formulation.
    friction_system : casadi.Function
        Relaxed: ``(A, b) = friction_system(x, u, r, f)``, the chain's system with the dolly
        friction forces ``f`` given instead of the bristles' (the Coulomb law stated apart,
        e.g. as complementarity constraints of an optimizer).
    dollies : casadi.Function
        ``(v_D, mu_D) = dollies(x)``: every dolly's speed along its MBC [m/s] and friction
        coefficient with the end zones (sec. 4.4).
    """

    dynamics: ca.Function
    outputs: ca.Function
    system: ca.Function
    reach: ca.Function
    extra_rates: ca.Function
    friction_system: ca.Function
    dollies: ca.Function


def build_chain(params: ModelParams, options: ChainOptions | None = None) -> ChainFunctions:
    """Build the chain's named CasADi functions (SX, expanded).

    Parameters
    ----------
    params : ModelParams
        The model (``n_mbc >= 1``; ``n_mbc = 1`` is the one-MBC model of eqs. 4.24-4.29).
    options : ChainOptions, optional
        Exact or smoothed, traction integral, Newton steps of the ``|N|`` problem.

    Returns
    -------
    ChainFunctions
        ``dynamics``, ``outputs``, ``system``, ``reach``, ``extra_rates``,
        ``friction_system`` and ``dollies``. With ``options.free_floor``, ``dynamics``,
        ``outputs``, ``system``, ``extra_rates`` and ``friction_system`` take a last input
        ``floor``: the values of those floor keys.
    """
    options = options or ChainOptions()
    chain = ChainSystem(params, options)
    w, residual = chain.solve(options.dolly_iterations)
    x, u = chain.x, chain.u
    # the free floor parameters, a last input of every function that depends on them
    floor, floor_name = ([chain.floor], ["floor"]) if options.free_floor else ([], [])
    dynamics = ca.Function("dynamics", [x, u, *floor], [chain.xdot(w)], ["x", "u", *floor_name],
                           ["xdot"])
    names = output_names(params.n_mbc, params.tail)
    outputs = ca.Function("outputs", [x, u, *floor], chain.output_values(w, residual),
                          ["x", "u", *floor_name], list(names))
    a, b = chain.system(chain.s, chain.r)
    system = ca.Function("system", [x, u, chain.s, chain.r, *floor], [a, b],
                         ["x", "u", "s", "r", *floor_name], ["A", "b"])
    reach = ca.Function(
        "reach",
        [x],
        [ca.vertcat(*[lk["reach"] for lk in chain.links]),
         ca.vertcat(*[lk["e_D"] for lk in chain.links])],
        ["x"],
        ["reach", "e_D"],
    )
    rates = chain.extra_rates(chain.bristles(chain.r)[1]) if chain.relaxed else []
    extra_rates = ca.Function("extra_rates", [x, u, chain.r, *floor], [ca.vertcat(*rates)],
                              ["x", "u", "r", *floor_name], ["rates"])
    forces = ca.SX.sym("f", chain.n_links)
    a_f, b_f = (chain.system(ca.DM.zeros(chain.n_links), chain.r, forces) if chain.relaxed
                else (ca.SX(a.shape[0], a.shape[1]), ca.SX(b.shape[0], 1)))  # seed: not defined
    friction_system = ca.Function("friction_system", [x, u, chain.r, forces, *floor],
                                  [a_f, b_f], ["x", "u", "r", "f", *floor_name], ["A", "b"])
    dollies = ca.Function("dollies", [x], [ca.vertcat(*[lk["v_D"] for lk in chain.links]),
                                           ca.vertcat(*[lk["mu"] for lk in chain.links])],
                          ["x"], ["v_D", "mu_D"])
    return ChainFunctions(dynamics=dynamics, outputs=outputs, system=system, reach=reach,
                          extra_rates=extra_rates, friction_system=friction_system,
                          dollies=dollies)


def exact_accelerations(system: ca.Function, x, u) -> tuple[np.ndarray, int]:
    """Exact chain accelerations by sign enumeration, as the seed does (end of sec. 4.3).

    Parameters
    ----------
    system : casadi.Function
        ``ChainFunctions.system`` of an exact build (``ChainOptions(exact=True)``).
    x : array_like, shape (6N,)
        State.
    u : array_like, shape (2N,)
        Track speeds.

    Returns
    -------
    w : numpy.ndarray, shape (9N - 6,) (+5 with a tail dolly)
        Unknowns ``[nudot_1, lambda_1, ..., nudot_N]`` of the first consistent sign pattern.
    solves : int
        Number of linear solves it took (at most 2^(number of dollies)).

    Raises
    ------
    RuntimeError
        If no sign pattern is consistent (``sign(N_k) = s_k`` for every dolly).
    """
    n_dollies = system.size1_in("s")
    zeros = np.zeros(n_dollies)
    for solves, signs in enumerate(itertools.product((1.0, -1.0), repeat=n_dollies), start=1):
        a, b = system(x, u, np.array(signs), zeros)
        w = np.linalg.solve(np.array(a), np.array(b).ravel())
        normal_forces = w[[9 * j + 7 for j in range(n_dollies)]]
        scale = 1e-9 * (1.0 + np.max(np.abs(w), initial=0.0))
        if np.all(np.array(signs) * normal_forces >= -scale):
            return w, solves
    raise RuntimeError(f"no consistent sign pattern of the dolly normal forces at x = {x}")
