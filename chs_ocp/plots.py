"""Figures and animation of a result: top view of the train, time series, ``animation.gif``.

:func:`plot_result` writes the PNG figures of a run into a directory, :func:`animate_result`
the animated top view. Both work headless: figures are drawn on the Agg canvas directly
(``matplotlib.pyplot`` and the global backend are not touched) and every file is written
atomically.

Colours are fixed per MBC (``C0`` for MBC 1, ``C1`` for MBC 2, ...); a dolly takes the colour
of the MBC it rides on, pig ``i`` the colour of MBC ``i``. In the track panels the right track
is a solid line, the left track dashed.

The top view draws, per MBC, its body footprint (``body_length x body_width``), its two track
contact patches (``track_length x track_width`` at ``+-tread/2``) and a chevron at the front;
per pig the bar from the dolly on MBC ``i+1`` (``r_{i+1} + e_D u_{i+1}``) to the rear pin of
MBC ``i`` (``r_i - e_r u_i``) as a ``pig.length x pig.width`` rectangle. A ``background`` (a
mine layout) is drawn underneath: a list of polygons (vertex arrays (m, 2) [m]) or a callable
``background(ax)`` that draws on the axes itself.
"""

from __future__ import annotations

import io
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from chs_ocp.model import Model
from chs_ocp.params import ModelParams
from chs_ocp.results import Result, atomic_write_bytes

__all__ = ["ANIMATION_FILE", "Background", "animate_result", "draw_train", "plot_result"]

ANIMATION_FILE = "animation.gif"

Background = Callable[[Axes], object] | Sequence[np.ndarray | Sequence[Sequence[float]]]
"""Polygons (each (m, 2) vertices [m]) or a callable ``background(ax)`` drawing a layout."""

_STYLE = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.3,
    "savefig.dpi": 110,
}
_DEG = 180.0 / math.pi
_KILO = 1e-3
_SNAPSHOTS = 6
_GIF_DPI = 90
_PIG_COLOUR = "0.45"
_TRACK_COLOUR = "0.25"
_BACKGROUND_COLOUR = "0.8"


def _colour(i: int) -> str:
    """Colour of MBC ``i`` (1-based)."""
    return f"C{(i - 1) % 10}"


# --------------------------------------------------------------------------------------------
# time-series figures, declared as data
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Curve:
    """One family of curves: ``name`` and ``label`` are templates in the index ``{i}``."""

    name: str
    label: str
    style: str = "-"


@dataclass(frozen=True)
class _Panel:
    """One axes: curves over an index range, a scale, a y label with unit, reference lines.

    ``over`` is ``"mbc"`` (i = 1..N), ``"dolly"`` (k = 2..N) or ``"pig"`` (i = 1..N-1);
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
    # file: (minimum number of MBCs, title, panels)
    "speeds.png": (1, "Speeds", (
        _Panel("forward $v_x$ [m/s]", (_Curve("vx_{i}", "MBC {i}"),)),
        _Panel("lateral $v_y$ [m/s]", (_Curve("vy_{i}", "MBC {i}"),)),
        _Panel("yaw rate $\\omega$ [deg/s]", (_Curve("omega_{i}", "MBC {i}"),), scale=_DEG),
        _Panel("track command [m/s]", (_Curve("VtR_{i}", "MBC {i} right", "-"),
                                               _Curve("VtL_{i}", "MBC {i} left", "--"))),
        _Panel("track ground [m/s]", _tracks("V_{side}_{i}", "MBC {i}")),
    )),
    "slips.png": (1, "Track slip", (
        _Panel("right track slip [-]", (_Curve("slip_R_{i}", "MBC {i}"),)),
        _Panel("left track slip [-]", (_Curve("slip_L_{i}", "MBC {i}"),)),
    )),
    "forces.png": (1, "Track forces", (
        _Panel("tractive effort [kN]", _tracks("F_{side}_{i}", "MBC {i}"), scale=_KILO),
        _Panel("resistance $R$ [kN]", _tracks("R_{side}_{i}", "MBC {i}"),
               scale=_KILO),
        _Panel("lateral $F_{lat}$ [kN]", (_Curve("F_lat_{i}", "MBC {i}"),),
               scale=_KILO),
        _Panel("turning $M_r$ [kN m]", (_Curve("M_r_{i}", "MBC {i}"),),
               scale=_KILO),
    )),
    "dollies.png": (2, "Dollies", (
        _Panel("position $e_D$ [m]", (_Curve("e_D_{i}", "dolly on MBC {i}"),),
               over="dolly", limits=_travel),
        _Panel("speed $v_D$ [m/s]", (_Curve("v_D_{i}", "dolly on MBC {i}"),),
               over="dolly"),
    )),
    "normal_forces.png": (2, "Dolly loads", (
        _Panel("normal force $N$ [kN]", (_Curve("N_{i}", "dolly on MBC {i}"),),
               over="dolly", scale=_KILO),
        _Panel("moment $T$ [kN m]", (_Curve("T_{i}", "dolly on MBC {i}"),),
               over="dolly", scale=_KILO),
    )),
    "pin_forces.png": (2, "Pin forces (global frame; pig i joins MBC i and MBC i+1)", (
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


def _indices(over: str, n_mbc: int) -> range:
    return {"mbc": range(1, n_mbc + 1), "dolly": range(2, n_mbc + 1),
            "pig": range(1, n_mbc)}[over]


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


def _title(result: Result, params: ModelParams, what: str) -> str:
    """Figure title: what, scenario (or model) name, and why the run stopped if it failed."""
    scenario = result.metadata.get("scenario") or {}
    title = f"{what}: {scenario.get('name') or params.name}"
    if not result.success:
        title += f"\nstopped at t = {result.t[-1]:.2f} s: {result.message}"
    return title


def _time_figure(result: Result, params: ModelParams, title: str,
                 panels: Sequence[_Panel]) -> Figure:
    """A column of time-series panels sharing the time axis, legends right of the axes."""
    fig = _figure((9.0, 0.8 + 2.0 * len(panels)))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, panel in zip(axes, panels, strict=True):
        for i in _indices(panel.over, params.n_mbc):
            for curve in panel.curves:
                data = _series(result, curve.name.format(i=i))
                if data is not None:
                    ax.plot(data[0], panel.scale * data[1], curve.style, color=_colour(i),
                            label=curve.label.format(i=i))
        for value, label in panel.limits(params) if panel.limits else ():
            ax.axhline(value, color="k", linestyle="--", linewidth=0.9, label=label or None)
        ax.set_ylabel(panel.ylabel)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    axes[-1].set_xlabel("time $t$ [s]")
    axes[-1].set_xlim(result.t[0], result.t[-1])
    fig.suptitle(title)
    return fig


# --------------------------------------------------------------------------------------------
# top view
# --------------------------------------------------------------------------------------------


def _rectangle(centre: np.ndarray, theta: float, length: float, width: float) -> np.ndarray:
    """Vertices (4, 2) [m] of a ``length x width`` rectangle centred at ``centre``, heading
    ``theta`` [rad]."""
    u = np.array([math.cos(theta), math.sin(theta)])
    n = np.array([-u[1], u[0]])
    corners = ((1, 1), (-1, 1), (-1, -1), (1, -1))
    return np.array([centre + 0.5 * (a * length * u + b * width * n) for a, b in corners])


def _train_shapes(params: ModelParams, pose: np.ndarray, e_d: np.ndarray) -> list[np.ndarray]:
    """Outlines of the train in drawing order: per MBC body, two tracks and a front chevron;
    then per pig its bar.

    Parameters
    ----------
    params : ModelParams
        Geometry.
    pose : ndarray, shape (N, 3)
        ``X, Y, theta`` of every MBC [m, m, rad].
    e_d : ndarray, shape (N - 1,)
        Dolly positions on MBCs 2..N [m].

    Returns
    -------
    list of ndarray
        ``4N + (N - 1)`` vertex arrays [m]: body, right track, left track, chevron of MBC 1,
        ..., then pig 1, ... .
    """
    shapes = []
    for (x, y, theta), m in zip(pose, params.mbcs, strict=True):
        centre = np.array([x, y])
        u = np.array([math.cos(theta), math.sin(theta)])
        n = np.array([-u[1], u[0]])
        shapes.append(_rectangle(centre, theta, m.body_length, m.body_width))
        for side in (-1.0, 1.0):
            shapes.append(_rectangle(centre + side * 0.5 * m.tread * n, theta, m.track_length,
                                     m.track_width))
        tip = centre + 0.45 * m.body_length * u
        base = tip - 0.2 * m.body_width * u
        shapes.append(np.array([tip, base + 0.25 * m.body_width * n,
                                base - 0.25 * m.body_width * n]))
    for j, e in enumerate(e_d):
        front, rear = pose[j], pose[j + 1]
        pin = front[:2] - params.mbcs[j].rear_pin_offset * np.array(
            [math.cos(front[2]), math.sin(front[2])])
        dolly = rear[:2] + e * np.array([math.cos(rear[2]), math.sin(rear[2])])
        axis = pin - dolly
        shapes.append(_rectangle(0.5 * (pin + dolly), math.atan2(axis[1], axis[0]),
                                 params.pig.length, params.pig.width))
    return shapes


def _shape_styles(n_mbc: int) -> list[dict]:
    """Patch properties (RGBA face and edge colours) in the order of :func:`_train_shapes`."""
    rgba = mpl.colors.to_rgba
    styles = []
    for i in range(1, n_mbc + 1):
        styles += [
            {"facecolor": rgba(_colour(i), 0.25), "edgecolor": rgba(_colour(i)), "zorder": 3},
            {"facecolor": rgba(_TRACK_COLOUR, 0.35), "edgecolor": rgba("none"), "zorder": 4},
            {"facecolor": rgba(_TRACK_COLOUR, 0.35), "edgecolor": rgba("none"), "zorder": 4},
            {"facecolor": rgba(_colour(i), 0.9), "edgecolor": rgba("none"), "zorder": 4},
        ]
    styles += [{"facecolor": rgba(_PIG_COLOUR, 0.35), "edgecolor": rgba("0.2"), "linewidth": 0.6,
                "zorder": 5}] * (n_mbc - 1)
    return styles


def _faded(colour: tuple[float, float, float, float], alpha: float) -> tuple[float, ...]:
    """``colour`` with its opacity multiplied by ``alpha``."""
    return (*colour[:3], colour[3] * alpha)


def _poses(result: Result, n_mbc: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n, N, 3) and dolly positions (n, N - 1) over the whole result."""
    pose = np.stack([np.column_stack([result.state(f"{s}_{i}") for s in ("X", "Y", "theta")])
                     for i in range(1, n_mbc + 1)], axis=1)
    e_d = np.column_stack([result.outputs[f"e_D_{k}"] for k in range(2, n_mbc + 1)]) \
        if n_mbc > 1 else np.zeros((result.t.size, 0))
    return pose, e_d


def draw_train(ax: Axes, params: ModelParams, pose: np.ndarray, e_d: np.ndarray,
               alpha: float = 1.0) -> list[Polygon]:
    """Draw the train outlines (MBC bodies, tracks, fronts, pigs) on ``ax``.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Top-view axes (x, y in metres).
    params : ModelParams
        Geometry.
    pose : ndarray, shape (N, 3)
        ``X, Y, theta`` of every MBC [m, m, rad].
    e_d : ndarray, shape (N - 1,)
        Dolly positions on MBCs 2..N [m].
    alpha : float
        Multiplies the opacity of every patch.

    Returns
    -------
    list of matplotlib.patches.Polygon
        The patches, in the order of their vertices in ``_train_shapes`` (update them with
        ``set_xy`` to move the train).
    """
    patches = []
    for xy, style in zip(_train_shapes(params, pose, e_d), _shape_styles(params.n_mbc),
                         strict=True):
        patch = Polygon(xy, closed=True, **{
            **style,
            "facecolor": _faded(style["facecolor"], alpha),
            "edgecolor": _faded(style["edgecolor"], alpha),
        })
        ax.add_patch(patch)
        patches.append(patch)
    return patches


def _draw_background(ax: Axes, background: Background | None) -> None:
    """Draw a mine layout underneath everything (zorder 1)."""
    if background is None:
        return
    if callable(background):
        background(ax)
        return
    for vertices in background:
        ax.add_patch(Polygon(np.asarray(vertices, dtype=float), closed=True,
                             facecolor=_BACKGROUND_COLOUR, edgecolor="0.5", zorder=1))


def _extent(params: ModelParams, pose: np.ndarray) -> tuple[float, float, float, float]:
    """Bounds ``(xmin, xmax, ymin, ymax)`` [m] of every MBC centre, padded to hold a body."""
    pad = 0.6 * max(m.body_length for m in params.mbcs) + 1.0
    x, y = pose[..., 0], pose[..., 1]
    return x.min() - pad, x.max() + pad, y.min() - pad, y.max() + pad


def _top_view_axes(params: ModelParams, pose: np.ndarray, axes_width: float, margins: tuple[
        float, float], background: Background | None) -> tuple[Figure, Axes]:
    """Figure with equal-aspect top-view axes sized to the motion, background drawn.

    ``axes_width`` [in] is the width of the axes box; ``margins`` [in] the room for labels,
    title and legend around it (horizontal, vertical). The shorter side of the motion's
    extent is widened so that the data fill the box (aspect between 0.3 and 1.2).
    """
    xmin, xmax, ymin, ymax = _extent(params, pose)
    ratio = float(np.clip((ymax - ymin) / (xmax - xmin), 0.3, 1.2))
    grow_y = 0.5 * (ratio * (xmax - xmin) - (ymax - ymin))
    grow_x = 0.5 * ((ymax - ymin) / ratio - (xmax - xmin))
    if grow_y > 0:
        ymin, ymax = ymin - grow_y, ymax + grow_y
    else:
        xmin, xmax = xmin - grow_x, xmax + grow_x
    fig = _figure((axes_width + margins[0], axes_width * ratio + margins[1]))
    ax = fig.add_subplot()
    _draw_background(ax, background)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("$X$ [m]")
    ax.set_ylabel("$Y$ [m]")
    return fig, ax


def _path_figure(result: Result, params: ModelParams, background: Background | None) -> Figure:
    """Top view: centre trajectories and the train at a few instants."""
    n = params.n_mbc
    pose, e_d = _poses(result, n)
    fig, ax = _top_view_axes(params, pose, 7.5, (2.2, 0.9), background)
    snapshots = np.unique(np.linspace(0, result.t.size - 1, _SNAPSHOTS).round().astype(int))
    spacing = 0.8 * params.mbcs[0].body_length
    labelled: list[np.ndarray] = []
    for k, alpha in zip(snapshots, np.linspace(0.3, 1.0, snapshots.size), strict=True):
        draw_train(ax, params, pose[k], e_d[k], alpha=alpha)
        spot = pose[k, 0, :2]
        if all(np.hypot(*(spot - other)) > spacing for other in labelled):
            ax.annotate(f"{result.t[k]:.0f} s", spot, ha="center", va="center", fontsize=8,
                        zorder=7, bbox={"boxstyle": "round,pad=0.15", "fc": "white",
                                        "alpha": 0.8, "lw": 0})
            labelled.append(spot)
    for i in range(1, n + 1):
        ax.plot(pose[:, i - 1, 0], pose[:, i - 1, 1], color=_colour(i), zorder=6,
                label=f"MBC {i} centre")
    if n > 1:
        ax.add_patch(Polygon(np.zeros((4, 2)), label="pig", **_shape_styles(n)[-1]))
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.set_title(_title(result, params, "Top view"))
    return fig


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------


def _figure(size: tuple[float, float]) -> Figure:
    """A new figure on its own Agg canvas (no pyplot state), laid out with constrained layout."""
    with mpl.rc_context(_STYLE):
        fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    """Render ``fig`` as PNG into ``path`` atomically."""
    buffer = io.BytesIO()
    with mpl.rc_context(_STYLE):
        fig.savefig(buffer, format="png")
    return atomic_write_bytes(path, buffer.getvalue())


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
        ``path.png``, ``speeds.png``, ``slips.png``, ``forces.png`` and for N >= 2
        ``dollies.png``, ``normal_forces.png``, ``pin_forces.png``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = model.params
    with mpl.rc_context(_STYLE):
        written = [_save(_path_figure(result, params, background), out / "path.png")]
        for name, (min_mbc, what, panels) in _FIGURES.items():
            if params.n_mbc >= min_mbc:
                fig = _time_figure(result, params, _title(result, params, what), panels)
                written.append(_save(fig, out / name))
    return written


def animate_result(result: Result, model: Model, out_path: str | os.PathLike,
                   fps: int = 12, max_frames: int = 120,
                   background: Background | None = None) -> Path:
    """Write an animated GIF of the train moving in top view.

    Parameters
    ----------
    result : Result
        As for :func:`plot_result`.
    model : Model
        The model (geometry).
    out_path : str or os.PathLike
        GIF file, e.g. ``results/run/animation.gif``; written atomically.
    fps : int
        Frames per second of the GIF.
    max_frames : int
        At most this many frames, evenly spaced in time (the last sample is always shown).
    background : list of polygons or callable, optional
        Mine layout drawn underneath.

    Returns
    -------
    Path
        ``out_path``.
    """
    path = Path(out_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    params = model.params
    n = params.n_mbc
    pose, e_d = _poses(result, n)
    frames = np.unique(np.linspace(0, result.t.size - 1, max(2, max_frames)).round().astype(int))
    with mpl.rc_context(_STYLE):
        fig, ax = _top_view_axes(params, pose, 6.5, (0.7, 0.8), background)
        for i in range(1, n + 1):
            ax.plot(pose[:, i - 1, 0], pose[:, i - 1, 1], color=_colour(i), linewidth=0.8,
                    alpha=0.4, zorder=2)
        patches = draw_train(ax, params, pose[0], e_d[0])
        label = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", zorder=8,
                        bbox={"boxstyle": "round,pad=0.3", "fc": "white", "alpha": 0.85})
        ax.set_title(_title(result, params, "Animation"))
        fig.canvas.draw()
        fig.set_layout_engine("none")  # freeze the layout: constrained layout per frame is slow

        def update(k: int) -> list:
            for patch, xy in zip(patches, _train_shapes(params, pose[k], e_d[k]), strict=True):
                patch.set_xy(xy)
            label.set_text(f"t = {result.t[k]:6.1f} s")
            return [*patches, label]

        animation = FuncAnimation(fig, update, frames=frames, blit=False)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".gif")
        os.close(fd)
        try:
            animation.save(tmp, writer=PillowWriter(fps=fps), dpi=_GIF_DPI)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        finally:
            Path(tmp).unlink(missing_ok=True)
    return path
