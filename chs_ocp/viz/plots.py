"""Time-series figures of a result, and :func:`plot_result` writing every PNG of a run.

:func:`plot_result` writes ``path.png`` (the top view of :mod:`chs_ocp.viz.topview`) and the
time-series figures declared in ``_FIGURES`` (speeds, slips, track forces; for trains dollies,
dolly loads, pin forces) into a directory. Headless and atomic, as the top view.

Colours are fixed per MBC (``C0`` for MBC 1, ``C1`` for MBC 2, ...); a dolly takes the colour
of the MBC it rides on, pig ``i`` the colour of MBC ``i``. In the track panels the right track
is a solid line, the left track dashed.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure

from chs_ocp.config.params import ModelParams
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result
from chs_ocp.viz.topview import (
    STYLE,
    Background,
    figure_title,
    mbc_colour,
    new_figure,
    path_figure,
    save_png,
)

__all__ = ["plot_result"]

_DEG = 180.0 / math.pi
_KILO = 1e-3


@dataclass(frozen=True)
class _Curve:
    """One family of curves: ``name`` and ``label`` are templates in the index ``{i}``."""

    name: str
    label: str
    style: str = "-"


@dataclass(frozen=True)
class _Panel:
    """One axes: curves over an index range, a scale, a y label with unit, reference lines.

    ``over`` is ``"mbc"`` (i = 1..N), ``"dolly"`` (k = 2..n_pig + 1, the tail dolly N + 1
    included), ``"pig"`` (i = 1..n_pig) or ``"first"`` (i = 1: one curve for the whole train);
    ``limits(params)`` gives dashed horizontal lines ``(value, label)`` in plotted units.
    """

    ylabel: str
    curves: tuple[_Curve, ...]
    over: str = "mbc"
    scale: float = 1.0
    limits: Callable[[ModelParams], Sequence[tuple[float, str]]] | None = None


def _tracks(template: str, label: str) -> tuple[_Curve, _Curve]:
    """Right (solid) and left (dashed) curves of a per-track quantity ``template % side``."""
    return (
        _Curve(template.format(side="R", i="{i}"), f"{label} right", "-"),
        _Curve(template.format(side="L", i="{i}"), f"{label} left", "--"),
    )


def _travel(params: ModelParams) -> tuple[tuple[float, str], ...]:
    dolly = params.dolly
    return ((dolly.travel_min, "travel limit"), (dolly.travel_max, ""))


_FIGURES: dict[str, tuple[int, str, tuple[_Panel, ...]]] = {
    # file: (minimum number of pigs, title, panels)
    "speeds.png": (0, "Speeds", (
        _Panel("forward $v_x$ [m/s]", (_Curve("vx_{i}", "MBC {i}"),)),
        _Panel("lateral $v_y$ [m/s]", (_Curve("vy_{i}", "MBC {i}"),)),
        _Panel("yaw rate $\\omega$ [deg/s]", (_Curve("omega_{i}", "MBC {i}"),), scale=_DEG),
        _Panel("track command [m/s]", (_Curve("VtR_{i}", "MBC {i} right", "-"),
                                               _Curve("VtL_{i}", "MBC {i} left", "--"))),
        _Panel("track ground [m/s]", _tracks("V_{side}_{i}", "MBC {i}")),
    )),
    "slips.png": (0, "Track slip", (
        _Panel("right track slip [-]", (_Curve("slip_R_{i}", "MBC {i}"),)),
        _Panel("left track slip [-]", (_Curve("slip_L_{i}", "MBC {i}"),)),
    )),
    "forces.png": (0, "Track forces", (
        _Panel("tractive effort [kN]", _tracks("F_{side}_{i}", "MBC {i}"), scale=_KILO),
        _Panel("resistance $R$ [kN]", _tracks("R_{side}_{i}", "MBC {i}"),
               scale=_KILO),
        _Panel("lateral $F_{lat}$ [kN]", (_Curve("F_lat_{i}", "MBC {i}"),),
               scale=_KILO),
        _Panel("turning $M_r$ [kN m]", (_Curve("M_r_{i}", "MBC {i}"),),
               scale=_KILO),
    )),
    "dollies.png": (1, "Dollies", (
        _Panel("position $e_D$ [m]", (_Curve("e_D_{i}", "dolly on MBC {i}"),),
               over="dolly", limits=_travel),
        _Panel("speed $v_D$ [m/s]", (_Curve("v_D_{i}", "dolly on MBC {i}"),),
               over="dolly"),
    )),
    "normal_forces.png": (1, "Dolly loads", (
        _Panel("normal force $N$ [kN]", (_Curve("N_{i}", "dolly on MBC {i}"),),
               over="dolly", scale=_KILO),
        _Panel("moment $T$ [kN m]", (_Curve("T_{i}", "dolly on MBC {i}"),),
               over="dolly", scale=_KILO),
    )),
    "tracking.png": (0, "Path following", (
        _Panel("lateral offset $e_y$ [m]", (_Curve("ey_{i}", "MBC {i}"),)),
        _Panel("heading error [deg]", (_Curve("epsi_{i}", "MBC {i}"),), scale=_DEG),
    )),
    "plan_tracking.png": (0, "Tracking the planned maneuver", (
        _Panel("distance from the planned position [m]",
               (_Curve("plan_error_{i}", "MBC {i}"),)),
        _Panel("plan phase [s]", (_Curve("plan_phase_s", "plan time tracked"),),
               over="first"),
    )),
    "clearances.png": (0, "Clearance to the pillars (exact; negative: touching)", (
        _Panel("MBC footprint [m]", (_Curve("clearance_mbc_{i}", "MBC {i}"),),
               limits=lambda params: ((0.0, "contact"),)),
        _Panel("pig bar [m]", (_Curve("clearance_pig_{i}", "pig {i}"),), over="pig",
               limits=lambda params: ((0.0, "contact"),)),
    )),
    "controller.png": (0, "NMPC solver (one point per control period)", (
        _Panel("solve time [ms]", (_Curve("mpc_solve_time_s", "all agents"),),
               over="first", scale=1e3),
        _Panel("iterations [-]", (_Curve("mpc_iterations", "all agents"),), over="first"),
        _Panel("largest slack [m]", (_Curve("mpc_max_slack_m", "all agents"),),
               over="first"),
    )),
    "pin_forces.png": (1, "Pin forces (global frame; pig i joins MBC i and MBC i+1)", (
        _Panel("pig on MBC $F_{PM,x}$ [kN]", (_Curve("F_PM_x_{i}", "pig {i}"),), over="pig",
               scale=_KILO),
        _Panel("pig on MBC $F_{PM,y}$ [kN]", (_Curve("F_PM_y_{i}", "pig {i}"),), over="pig",
               scale=_KILO),
        _Panel("dolly on pig $F_{DP,x}$ [kN]", (_Curve("F_DP_x_{i}", "pig {i}"),), over="pig",
               scale=_KILO),
        _Panel("dolly on pig $F_{DP,y}$ [kN]", (_Curve("F_DP_y_{i}", "pig {i}"),), over="pig",
               scale=_KILO),
    )),
}


def _indices(over: str, params: ModelParams) -> range:
    """MBCs 1..N, dollies 2..n_pig + 1 (the tail dolly N + 1 included), pigs 1..n_pig."""
    return {"mbc": range(1, params.n_mbc + 1), "dolly": range(2, params.n_pig + 2),
            "pig": range(1, params.n_pig + 1), "first": range(1, 2)}[over]


def _has_data(result: Result, params: ModelParams, panels: Sequence[_Panel]) -> bool:
    """Whether any curve of the figure is in the result (optional figures are skipped)."""
    return any(_series(result, curve.name.format(i=i)) is not None
               for panel in panels for i in _indices(panel.over, params)
               for curve in panel.curves)


def _series(result: Result, name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Time and values of a state, input or output called ``name`` (None if absent)."""
    if name in result.state_names:
        return result.t, result.state(name)
    if name in result.input_names:
        values = result.input(name)
        return result.t[: values.shape[0]], values
    if name in result.outputs:
        return result.t, result.outputs[name]
    return None


def _time_figure(result: Result, params: ModelParams, title: str,
                 panels: Sequence[_Panel]) -> Figure:
    """A column of time-series panels sharing the time axis, legends right of the axes."""
    fig = new_figure((9.0, 0.8 + 2.0 * len(panels)))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, panel in zip(axes, panels, strict=True):
        for i in _indices(panel.over, params):
            for curve in panel.curves:
                data = _series(result, curve.name.format(i=i))
                if data is not None:
                    label = curve.label.format(i=i)
                    if i > params.n_mbc:  # the tail dolly, on the rail
                        label = label.replace(f"dolly on MBC {i}", "tail dolly")
                    ax.plot(data[0], panel.scale * data[1], curve.style,
                            color=mbc_colour(min(i, params.n_mbc)), label=label)
        for value, label in panel.limits(params) if panel.limits else ():
            ax.axhline(value, color="k", linestyle="--", linewidth=0.9, label=label or None)
        ax.set_ylabel(panel.ylabel)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    axes[-1].set_xlabel("time $t$ [s]")
    axes[-1].set_xlim(result.t[0], result.t[-1])
    fig.suptitle(title)
    return fig


def plot_result(result: Result, model: Model, out_dir: str | os.PathLike,
                background: Background | None = None) -> list[Path]:
    """Write the PNG figures of a train result into ``out_dir``.

    Parameters
    ----------
    result : Result
        States ``X_i, Y_i, theta_i, vx_i, vy_i, omega_i``, inputs ``VtR_i, VtL_i`` and the
        model outputs (missing curves are left out).
    model : Model
        The model (geometry, dolly travel).
    out_dir : str or os.PathLike
        Directory (created if needed).
    background : list of polygons or callable, optional
        Mine layout drawn under the top view (see the module docstring).

    Returns
    -------
    list of Path
        ``path.png``, ``speeds.png``, ``slips.png``, ``forces.png`` and with pigs (N >= 2 or
        ``tail``) ``dollies.png``, ``normal_forces.png``, ``pin_forces.png``; when the result
        has the outputs, ``tracking.png`` (``ey_i``, ``epsi_i``), ``clearances.png``
        (``clearance_mbc_i``, ``clearance_pig_i``) and ``controller.png``
        (``mpc_solve_time_s``, ``mpc_iterations``, ``mpc_max_slack_m``),
        ``floor_estimate.png`` (``floor_<key>``, ``plant_<key>``: the floor estimated beside
        the NMPC).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = model.params
    with mpl.rc_context(STYLE):
        written = [save_png(path_figure(result, model, background), out / "path.png")]
        for name, (min_pig, what, panels) in _FIGURES.items():
            if params.n_pig >= min_pig and _has_data(result, params, panels):
                fig = _time_figure(result, params, figure_title(result, params, what), panels)
                written.append(save_png(fig, out / name))
        keys = [name.removeprefix("plant_") for name in result.outputs
                if name.startswith("plant_")]
        if keys:
            fig = _floor_figure(result, keys, figure_title(result, params, "Floor estimate"))
            written.append(save_png(fig, out / "floor_estimate.png"))
    return written


def _floor_figure(result: Result, keys: Sequence[str], title: str) -> Figure:
    """The floor estimated beside the NMPC (outputs ``floor_<key>``, its 95 % interval
    ``floor_<key>_low`` / ``_high``, the plant's ``plant_<key>``), one panel per key."""
    fig = new_figure((9.0, 0.8 + 2.0 * len(keys)))
    axes = fig.subplots(len(keys), 1, sharex=True, squeeze=False)[:, 0]
    t = result.t
    for ax, key in zip(axes, keys, strict=True):
        out = result.outputs
        ax.fill_between(t, out[f"floor_{key}_low"], out[f"floor_{key}_high"], color="C0",
                        alpha=0.2, linewidth=0, label="95 % interval")
        ax.plot(t, out[f"floor_{key}"], color="C0", label="estimate in use")
        ax.plot(t, out[f"plant_{key}"], "k--", linewidth=1.0, label="plant")
        ax.set_ylabel(key.replace("_deg", " [deg]").replace("shear_modulus", "K [m]"))
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    axes[-1].set_xlabel("time $t$ [s]")
    axes[-1].set_xlim(t[0], t[-1])
    fig.suptitle(title)
    return fig
