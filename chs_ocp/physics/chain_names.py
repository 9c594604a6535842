"""Names of the chain's states, inputs and named outputs (1-based, per MBC, pig and dolly).

Declared once here and reused by the model, the plots, the result files and the
python-control export: :func:`state_names`, :func:`input_names`, :func:`output_names`, and
:func:`link_outputs`, the outputs of one pig-dolly link in the order the chain computes them.
"""

from __future__ import annotations

from chs_ocp.physics import mbc
from chs_ocp.physics.terrain import TRACK_FORCE_OUTPUTS

__all__ = ["LINK_FORCE_NAMES", "input_names", "link_outputs", "output_names", "state_names"]

LINK_FORCE_NAMES = ("F_PM_x", "F_PM_y", "F_DP_x", "F_DP_y", "N", "T")
"""Constraint forces of a link, in the order of the unknown vector."""


def state_names(n_mbc: int) -> tuple[str, ...]:
    """State names ``X_1, Y_1, theta_1, vx_1, vy_1, omega_1, X_2, ...``."""
    return tuple(f"{s}_{i}" for i in range(1, n_mbc + 1) for s in mbc.STATE_NAMES)


def input_names(n_mbc: int) -> tuple[str, ...]:
    """Input names ``VtR_1, VtL_1, VtR_2, ...``."""
    return tuple(f"{s}_{i}" for i in range(1, n_mbc + 1) for s in mbc.INPUT_NAMES)


#: Outputs of a link and whether they are indexed by the dolly (k = i + 1) or the pig (i).
_LINK_OUTPUTS = (("theta_P", False), ("e_D", True), ("v_D", True), ("N", True), ("T", True),
                 ("mu_D", True), ("f_D", True), ("F_PM_x", False), ("F_PM_y", False),
                 ("F_DP_x", False), ("F_DP_y", False))


def output_names(n_mbc: int, tail: bool = False) -> tuple[str, ...]:
    """Named outputs of the chain, 1-based: per MBC, per pig ``i`` and dolly ``k = i + 1``.

    Per MBC ``i``: ``F_R_i, F_L_i, R_R_i, R_L_i, F_lat_i, M_r_i, slip_R_i, slip_L_i, d_i,
    R_t_i`` (see :func:`chs_ocp.physics.terrain.track_forces`) and the track ground speeds
    ``V_R_i, V_L_i``. Per pig ``i`` (joining MBC ``i`` and ``i+1``): ``theta_P_i``,
    ``F_PM_x_i, F_PM_y_i`` (force of pig on MBC ``i`` at the pin, global frame [N]),
    ``F_DP_x_i, F_DP_y_i`` (force of dolly on pig [N]). Per dolly ``k`` on MBC ``k``:
    ``e_D_k`` [m], ``v_D_k`` [m/s], ``N_k`` (normal force of MBC on dolly along ``-n_k`` [N]),
    ``T_k`` [N m], ``mu_D_k`` (end-zone friction coefficient), ``f_D_k`` (friction force
    on MBC ``k`` along its axis [N]). With ``tail``, pig ``N`` and the tail dolly ``N+1`` on
    the fixed rail have the same outputs except ``T`` (the rail holds the dolly's heading).
    Last, ``dolly_residual`` [N]: the change of ``N`` in the last Newton step of the ``|N|``
    problem (0 when converged).
    """
    names = [f"{s}_{i}" for i in range(1, n_mbc + 1) for s in TRACK_FORCE_OUTPUTS]
    for i in range(1, n_mbc + int(tail)):
        names += [f"{s}_{i + 1 if by_dolly else i}" for s, by_dolly in link_outputs(i == n_mbc)]
    names.append("dolly_residual")
    return tuple(names)


def link_outputs(tail: bool) -> tuple[tuple[str, bool], ...]:
    """Outputs of one link (the tail dolly has no torque ``T``: the rail holds its heading)."""
    return tuple(item for item in _LINK_OUTPUTS if not (tail and item[0] == "T"))
