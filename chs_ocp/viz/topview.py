"""Top view of the train in the mine: :func:`draw_train`, the ``path.png`` figure, the animation.

The top view draws, per MBC, its body footprint (``body_length x body_width``), its two track
contact patches (``track_length x track_width`` at ``+-tread/2``) and a chevron at the front;
per pig the bar from the dolly on MBC ``i+1`` (``r_{i+1} + e_D u_{i+1}``) to the rear pin of
MBC ``i`` (``r_i - e_r u_i``) as a ``pig.length x pig.width`` rectangle. A ``tail = true``
train also has pig ``N``, from the tail dolly on the fixed belt-tailpiece rail
(``model.options.tail_rail = (x, y, heading)``) to MBC ``N``: the rail is drawn as a thin bar
over the dolly travel ``[travel_min, travel_max]`` from its origin, the tail dolly as a square.
A ``background`` (a mine layout) is drawn underneath: a list of polygons (vertex arrays (m, 2)
[m]) or a callable ``background(ax)`` that draws on the axes itself.

Colours are fixed per MBC (``C0`` for MBC 1, ``C1`` for MBC 2, ...); pigs are grey. Figures are
drawn on their own Agg canvas (``matplotlib.pyplot`` and the global backend are not touched),
so everything works headless, and every file is written atomically. The figure helpers here
(:func:`new_figure`, :func:`save_png`, :func:`mbc_colour`, :func:`figure_title`) are shared
with the time-series figures of :mod:`chs_ocp.viz.plots`.
"""

from __future__ import annotations

import io
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from chs_ocp.config.params import ModelParams
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result, atomic_write_bytes

__all__ = ["ANIMATION_FILE", "BACKGROUND_COLOUR", "STYLE", "Background", "Rail", "animate_result",
           "draw_train", "figure_title", "mbc_colour", "new_figure", "path_figure", "save_png"]

ANIMATION_FILE = "animation.gif"

Background = Callable[[Axes], object] | Sequence[np.ndarray | Sequence[Sequence[float]]]
"""Polygons (each (m, 2) vertices [m]) or a callable ``background(ax)`` drawing a layout."""

STYLE = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.3,
    "savefig.dpi": 110,
}
"""Matplotlib rc settings of every figure of the package."""

_SNAPSHOTS = 6
_GIF_DPI = 90
_PIG_COLOUR = "0.45"
_TRACK_COLOUR = "0.25"
BACKGROUND_COLOUR = "0.8"
"""Face colour of the mine's solid polygons (pillars, barriers)."""
_RAIL_COLOUR = "0.15"


def mbc_colour(i: int) -> str:
    """Colour of MBC ``i`` (1-based)."""
    return f"C{(i - 1) % 10}"


def figure_title(result: Result, params: ModelParams, what: str) -> str:
    """Figure title: what, scenario (or model) name, and why the run stopped if it failed."""
    scenario = result.metadata.get("scenario") or {}
    title = f"{what}: {scenario.get('name') or params.name}"
    if not result.success:
        title += f"\nstopped at t = {result.t[-1]:.2f} s: {result.message}"
    return title


def new_figure(size: tuple[float, float]) -> Figure:
    """A new figure on its own Agg canvas (no pyplot state), laid out with constrained layout."""
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path: Path) -> Path:
    """Render ``fig`` as PNG into ``path`` atomically."""
    buffer = io.BytesIO()
    with mpl.rc_context(STYLE):
        fig.savefig(buffer, format="png")
    return atomic_write_bytes(path, buffer.getvalue())


def _rectangle(centre: np.ndarray, theta: float, length: float, width: float) -> np.ndarray:
    """Vertices (4, 2) [m] of a ``length x width`` rectangle centred at ``centre``, heading
    ``theta`` [rad]."""
    u = np.array([math.cos(theta), math.sin(theta)])
    n = np.array([-u[1], u[0]])
    corners = ((1, 1), (-1, 1), (-1, -1), (1, -1))
    return np.array([centre + 0.5 * (a * length * u + b * width * n) for a, b in corners])


Rail = tuple[float, float, float]
"""Pose ``(X [m], Y [m], heading [rad])`` of the tail rail (``ChainOptions.tail_rail``)."""

_RAIL_WIDTH = 0.25
_DOLLY_SIZE = 0.8


def _unit(theta: float) -> np.ndarray:
    return np.array([math.cos(theta), math.sin(theta)])


def _train_shapes(params: ModelParams, pose: np.ndarray, e_d: np.ndarray,
                  rail: Rail | None = None) -> list[np.ndarray]:
    """Outlines of the train in drawing order: per MBC body, two tracks and a front chevron;
    then per pig its bar; with a tail, then the rail and the tail dolly.

    Parameters
    ----------
    params : ModelParams
        Geometry.
    pose : ndarray, shape (N, 3)
        ``X, Y, theta`` of every MBC [m, m, rad].
    e_d : ndarray, shape (n_pig,)
        Dolly positions on MBCs 2..N [m], then (``tail``) of the tail dolly along the rail.
    rail : tuple of float, optional
        Rail pose of a ``tail`` model (default ``(0, 0, 0)``, as ``ChainOptions``).

    Returns
    -------
    list of ndarray
        ``4N + n_pig (+ 2 with a tail)`` vertex arrays [m]: body, right track, left track,
        chevron of MBC 1, ..., then pig 1, ..., pig n_pig, then the rail (a thin bar over
        the dolly travel) and the tail dolly (a square).
    """
    rail_pose = np.asarray((0.0, 0.0, 0.0) if rail is None else rail, dtype=float)
    shapes = []
    for (x, y, theta), m in zip(pose, params.mbcs, strict=True):
        centre = np.array([x, y])
        u = _unit(theta)
        n = np.array([-u[1], u[0]])
        shapes.append(_rectangle(centre, theta, m.body_length, m.body_width))
        for side in (-1.0, 1.0):
            shapes.append(_rectangle(centre + side * 0.5 * m.tread * n, theta, m.track_length,
                                     m.track_width))
        tip = centre + 0.45 * m.body_length * u
        base = tip - 0.2 * m.body_width * u
        shapes.append(np.array([tip, base + 0.25 * m.body_width * n,
                                base - 0.25 * m.body_width * n]))
    n_mbc = params.n_mbc
    for j, e in enumerate(e_d):
        front = pose[j]
        rear = pose[j + 1] if j + 1 < n_mbc else rail_pose
        pin = front[:2] - params.mbcs[j].rear_pin_offset * _unit(front[2])
        dolly = rear[:2] + e * _unit(rear[2])
        axis = pin - dolly
        shapes.append(_rectangle(0.5 * (pin + dolly), math.atan2(axis[1], axis[0]),
                                 params.pig.length, params.pig.width))
    if params.tail:
        travel = params.dolly
        u = _unit(rail_pose[2])
        middle = rail_pose[:2] + 0.5 * (travel.travel_min + travel.travel_max) * u
        shapes.append(_rectangle(middle, rail_pose[2], travel.travel_max - travel.travel_min,
                                 _RAIL_WIDTH))
        shapes.append(_rectangle(rail_pose[:2] + e_d[-1] * u, rail_pose[2], _DOLLY_SIZE,
                                 _DOLLY_SIZE))
    return shapes


def _shape_styles(params: ModelParams) -> list[dict]:
    """Patch properties (RGBA face and edge colours) in the order of :func:`_train_shapes`."""
    rgba = mpl.colors.to_rgba
    styles = []
    for i in range(1, params.n_mbc + 1):
        colour = mbc_colour(i)
        styles += [
            {"facecolor": rgba(colour, 0.25), "edgecolor": rgba(colour), "zorder": 3},
            {"facecolor": rgba(_TRACK_COLOUR, 0.35), "edgecolor": rgba("none"), "zorder": 4},
            {"facecolor": rgba(_TRACK_COLOUR, 0.35), "edgecolor": rgba("none"), "zorder": 4},
            {"facecolor": rgba(colour, 0.9), "edgecolor": rgba("none"), "zorder": 4},
        ]
    styles += [{"facecolor": rgba(_PIG_COLOUR, 0.35), "edgecolor": rgba("0.2"), "linewidth": 0.6,
                "zorder": 5}] * params.n_pig
    if params.tail:
        styles += [
            {"facecolor": rgba(_RAIL_COLOUR, 0.8), "edgecolor": rgba("none"), "zorder": 2},
            {"facecolor": rgba(_PIG_COLOUR, 0.8), "edgecolor": rgba("0.1"), "linewidth": 0.6,
             "zorder": 6},
        ]
    return styles


def _faded(colour: tuple[float, float, float, float], alpha: float) -> tuple[float, ...]:
    """``colour`` with its opacity multiplied by ``alpha``."""
    return (*colour[:3], colour[3] * alpha)


def _poses(result: Result, params: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    """Poses (n, N, 3) and dolly positions (n, n_pig) over the whole result."""
    pose = np.stack([np.column_stack([result.state(f"{s}_{i}") for s in ("X", "Y", "theta")])
                     for i in range(1, params.n_mbc + 1)], axis=1)
    dollies = range(2, params.n_pig + 2)
    e_d = np.column_stack([result.outputs[f"e_D_{k}"] for k in dollies]) \
        if params.n_pig else np.zeros((result.t.size, 0))
    return pose, e_d


def _rail_of(model: Model) -> Rail | None:
    """The rail pose of a ``tail`` model (None without a tail)."""
    return tuple(model.options.tail_rail) if model.params.tail else None


def draw_train(ax: Axes, params: ModelParams, pose: np.ndarray, e_d: np.ndarray,
               alpha: float = 1.0, rail: Rail | None = None) -> list[Polygon]:
    """Draw the train outlines (MBC bodies, tracks, fronts, pigs; tail rail and dolly) on ``ax``.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Top-view axes (x, y in metres).
    params : ModelParams
        Geometry.
    pose : ndarray, shape (N, 3)
        ``X, Y, theta`` of every MBC [m, m, rad].
    e_d : ndarray, shape (n_pig,)
        Dolly positions on MBCs 2..N [m], then (``params.tail``) the tail dolly's along the
        rail.
    alpha : float
        Multiplies the opacity of every patch.
    rail : tuple of float, optional
        ``(X, Y, heading)`` of the belt-tailpiece rail of a ``tail`` model
        (``model.options.tail_rail``; default ``(0, 0, 0)``).

    Returns
    -------
    list of matplotlib.patches.Polygon
        The patches, in the order of their vertices in ``_train_shapes`` (update them with
        ``set_xy`` to move the train).
    """
    patches = []
    for xy, style in zip(_train_shapes(params, pose, e_d, rail), _shape_styles(params),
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
                             facecolor=BACKGROUND_COLOUR, edgecolor="0.5", zorder=1))


def _extent(params: ModelParams, pose: np.ndarray,
            rail: Rail | None) -> tuple[float, float, float, float]:
    """Bounds ``(xmin, xmax, ymin, ymax)`` [m] of every MBC centre (and the rail's travel),
    padded to hold a body."""
    pad = 0.6 * max(m.body_length for m in params.mbcs) + 1.0
    x, y = pose[..., 0].ravel(), pose[..., 1].ravel()
    if rail is not None:
        ends = np.array(rail[:2]) + np.outer((params.dolly.travel_min, params.dolly.travel_max),
                                             _unit(rail[2]))
        x, y = np.concatenate((x, ends[:, 0])), np.concatenate((y, ends[:, 1]))
    return x.min() - pad, x.max() + pad, y.min() - pad, y.max() + pad


def _top_view_axes(params: ModelParams, pose: np.ndarray, rail: Rail | None, axes_width: float,
                   margins: tuple[float, float],
                   background: Background | None) -> tuple[Figure, Axes]:
    """Figure with equal-aspect top-view axes sized to the motion, background drawn.

    ``axes_width`` [in] is the width of the axes box; ``margins`` [in] the room for labels,
    title and legend around it (horizontal, vertical). The shorter side of the motion's
    extent is widened so that the data fill the box (aspect between 0.3 and 1.2).
    """
    xmin, xmax, ymin, ymax = _extent(params, pose, rail)
    ratio = float(np.clip((ymax - ymin) / (xmax - xmin), 0.3, 1.2))
    grow_y = 0.5 * (ratio * (xmax - xmin) - (ymax - ymin))
    grow_x = 0.5 * ((ymax - ymin) / ratio - (xmax - xmin))
    if grow_y > 0:
        ymin, ymax = ymin - grow_y, ymax + grow_y
    else:
        xmin, xmax = xmin - grow_x, xmax + grow_x
    fig = new_figure((axes_width + margins[0], axes_width * ratio + margins[1]))
    ax = fig.add_subplot()
    _draw_background(ax, background)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("$X$ [m]")
    ax.set_ylabel("$Y$ [m]")
    return fig, ax


def path_figure(result: Result, model: Model, background: Background | None = None) -> Figure:
    """Top view (``path.png``): centre trajectories and the train at a few instants.

    Parameters
    ----------
    result : Result
        States ``X_i, Y_i, theta_i`` and outputs ``e_D_k`` (k = 2..n_pig + 1).
    model : Model
        Geometry and, with ``tail``, the rail pose ``model.options.tail_rail``.
    background : list of polygons or callable, optional
        Mine layout drawn underneath (see the module docstring).

    Returns
    -------
    matplotlib.figure.Figure
    """
    params = model.params
    rail = _rail_of(model)
    n = params.n_mbc
    pose, e_d = _poses(result, params)
    fig, ax = _top_view_axes(params, pose, rail, 7.5, (2.2, 0.9), background)
    snapshots = np.unique(np.linspace(0, result.t.size - 1, _SNAPSHOTS).round().astype(int))
    spacing = 0.8 * params.mbcs[0].body_length
    labelled: list[np.ndarray] = []
    for k, alpha in zip(snapshots, np.linspace(0.3, 1.0, snapshots.size), strict=True):
        draw_train(ax, params, pose[k], e_d[k], alpha=alpha, rail=rail)
        spot = pose[k, 0, :2]
        if all(np.hypot(*(spot - other)) > spacing for other in labelled):
            ax.annotate(f"{result.t[k]:.0f} s", spot, ha="center", va="center", fontsize=8,
                        zorder=7, bbox={"boxstyle": "round,pad=0.15", "fc": "white",
                                        "alpha": 0.8, "lw": 0})
            labelled.append(spot)
    for i in range(1, n + 1):
        ax.plot(pose[:, i - 1, 0], pose[:, i - 1, 1], color=mbc_colour(i), zorder=6,
                label=f"MBC {i} centre")
    if params.n_pig:
        ax.add_patch(Polygon(np.zeros((4, 2)), label="pig", **_shape_styles(params)[4 * n]))
    if params.tail:
        ax.add_patch(Polygon(np.zeros((4, 2)), label="tail rail", **_shape_styles(params)[-2]))
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.set_title(figure_title(result, params, "Top view"))
    return fig


def animate_result(result: Result, model: Model, out_path: str | os.PathLike,
                   fps: int = 12, max_frames: int = 120,
                   background: Background | None = None) -> Path:
    """Write an animated GIF of the train moving in top view.

    Parameters
    ----------
    result : Result
        As for :func:`plot_result`.
    model : Model
        The model (geometry; the rail pose of a ``tail`` model).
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
    rail = _rail_of(model)
    n = params.n_mbc
    pose, e_d = _poses(result, params)
    frames = np.unique(np.linspace(0, result.t.size - 1, max(2, max_frames)).round().astype(int))
    with mpl.rc_context(STYLE):
        fig, ax = _top_view_axes(params, pose, rail, 6.5, (0.7, 0.8), background)
        for i in range(1, n + 1):
            ax.plot(pose[:, i - 1, 0], pose[:, i - 1, 1], color=mbc_colour(i), linewidth=0.8,
                    alpha=0.4, zorder=2)
        patches = draw_train(ax, params, pose[0], e_d[0], rail=rail)
        label = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", zorder=8,
                        bbox={"boxstyle": "round,pad=0.3", "fc": "white", "alpha": 0.85})
        ax.set_title(figure_title(result, params, "Animation"))
        fig.canvas.draw()
        fig.set_layout_engine("none")  # freeze the layout: constrained layout per frame is slow

        def update(k: int) -> list:
            shapes = _train_shapes(params, pose[k], e_d[k], rail)
            for patch, xy in zip(patches, shapes, strict=True):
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
