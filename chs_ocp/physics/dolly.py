"""What a pig and its dolly put on an MBC: vertical pin loads and the dolly friction coefficient.

:func:`pin_loads` gives the vertical loads of half a pig at the rear pin and of the dolly (with
half a pig) at its position, for the track pressure (:func:`chs_ocp.physics.terrain.pressure`).

End-zone friction (sec. 4.4, Fig. 4.8 missing, :func:`end_zone_friction`): ``mu(e) = mu +
(mu_end - mu) (exp(-k (e - e_min)/w) + exp(-k (e_max - e)/w))`` with ``k = ln 100``: the
coefficient reaches ``mu_end`` at a travel limit and its excess falls to 1% one zone width
``w`` inside. Beyond a limit (where a simulation stops anyway) it keeps growing up to 100
times ``mu_end`` one zone width outside, and is constant further out, so that an optimizer's
trial points stay finite.
"""

from __future__ import annotations

import math

import casadi as ca

from chs_ocp.config.params import GRAVITY, DollyParams, ModelParams

__all__ = ["END_ZONE_DECAY", "end_zone_friction", "pin_loads"]

#: Decay rate of the end-zone friction: excess falls to 1% one zone width from the limit.
END_ZONE_DECAY = math.log(100.0)


def pin_loads(params: ModelParams, j: int, e_d=None) -> list:
    """Vertical pin loads ``(F_z, x)`` on MBC ``j`` (0-based), for :func:`terrain.pressure`.

    Half a pig at the rear pin (if pig ``j+1`` exists, the tail pig included), and the dolly
    plus half a pig at the dolly position ``e_d`` (MBC 2..N; ``e_d`` float or SX; None leaves
    the dolly load out) [N, m].
    """
    m = params.mbcs[j]
    half_pig = 0.5 * params.pig.mass * GRAVITY
    loads = []
    if j < params.n_mbc - 1 + int(params.tail):
        loads.append((-half_pig, -m.rear_pin_offset))
    if j > 0 and e_d is not None:
        loads.append((-(params.dolly.mass * GRAVITY + half_pig), e_d))
    return loads


def end_zone_friction(dolly: DollyParams, e_d):
    """Dolly friction coefficient over the travel range (sec. 4.4), smooth in ``e_D``.

    Parameters
    ----------
    dolly : DollyParams
        ``friction`` (mu away from the limits), ``end_zone_friction`` (value at a limit),
        ``end_zone_width`` [m], ``travel_min``, ``travel_max`` [m].
    e_d : casadi.SX or float
        Dolly position on its MBC [m].

    Returns
    -------
    casadi.SX or float
        ``mu + (mu_end - mu) (exp(-k (e - e_min)/w) + exp(-k (e_max - e)/w))``, ``k = ln 100``.
    """
    w = dolly.end_zone_width
    k = END_ZONE_DECAY / w
    excess = dolly.end_zone_friction - dolly.friction
    inside_min = ca.fmax(e_d - dolly.travel_min, -w)
    inside_max = ca.fmax(dolly.travel_max - e_d, -w)
    return dolly.friction + excess * (ca.exp(-k * inside_min) + ca.exp(-k * inside_max))
