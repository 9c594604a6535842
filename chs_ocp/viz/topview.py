"""Top view of the train in the mine: the ``path.png`` figure and the animation.

:func:`path_figure` draws the centre trajectories and the train at a few instants
(:func:`chs_ocp.viz.train.draw_train`), :func:`animate_result` writes an animated GIF of the
train moving. A ``background`` (a mine layout) is drawn underneath: a list of polygons (vertex
arrays (m, 2) [m]) or a callable ``background(ax)`` that draws on the axes itself. Figures are
headless and written atomically, with the helpers of :mod:`chs_ocp.viz.figure` (re-exported
here, as are the train drawing's :func:`draw_train` and :data:`Rail`, for the time-series
figures of :mod:`chs_ocp.viz.plots`).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from chs_ocp.config.params import ModelParams
from chs_ocp.physics.model import Model
from chs_ocp.sim.results import Result
from chs_ocp.viz.figure import STYLE, figure_title, mbc_colour, new_figure, save_png
from chs_ocp.viz.train import Rail, draw_train, shape_styles, train_shapes, unit_vector

__all__ = ["ANIMATION_FILE", "BACKGROUND_COLOUR", "STYLE", "Background", "Rail", "animate_result",
           "draw_train", "figure_title", "mbc_colour", "new_figure", "path_figure", "save_png"]

ANIMATION_FILE = "animation.gif"

Background = Callable[[Axes], object] | Sequence[np.ndarray | Sequence[Sequence[float]]]
"""Polygons (each (m, 2) vertices [m]) or a callable ``background(ax)`` drawing a layout."""

_SNAPSHOTS = 6
_GIF_DPI = 90
BACKGROUND_COLOUR = "0.8"
"""Face colour of the mine's solid polygons (pillars, barriers)."""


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
                                             unit_vector(rail[2]))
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
        States ``X_i, Y_i, theta_i`` and outputs ``e_D_k`` (k = 2..n_pig + 1); with outputs
        ``plan_x_i, plan_y_i`` (an NMPC that tracked a plan) the planned centres, dotted.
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
        if f"plan_x_{i}" in result.outputs:  # a run that tracked a planned maneuver
            ax.plot(result.outputs[f"plan_x_{i}"], result.outputs[f"plan_y_{i}"], ":",
                    color="black", lw=1.0, zorder=6, label="planned" if i == 1 else None)
    if params.n_pig:
        ax.add_patch(Polygon(np.zeros((4, 2)), label="pig", **shape_styles(params)[4 * n]))
    if params.tail:
        ax.add_patch(Polygon(np.zeros((4, 2)), label="tail rail", **shape_styles(params)[-2]))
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
            shapes = train_shapes(params, pose[k], e_d[k], rail)
            for patch, xy in zip(patches, shapes, strict=True):
                patch.set_xy(xy)
            label.set_text(f"t = {result.t[k]:6.1f} s")
            return [*patches, label]

        animation = FuncAnimation(fig, update, frames=frames, blit=False)
        tmp = None
        try:  # the temporary file made inside: a stop signal leaves none behind
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".gif")
            os.close(fd)
            animation.save(tmp, writer=PillowWriter(fps=fps), dpi=_GIF_DPI)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        finally:
            if tmp is not None:
                Path(tmp).unlink(missing_ok=True)
    return path
