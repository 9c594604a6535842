"""Figure helpers shared by every figure of the package: style, canvas, PNG, colours, titles.

Figures are drawn on their own Agg canvas (:func:`new_figure`; ``matplotlib.pyplot`` and the
global backend are not touched), so everything works headless, and every file is written
atomically (:func:`save_png`). Colours are fixed per MBC (:func:`mbc_colour`: ``C0`` for MBC
1, ``C1`` for MBC 2, ...).
"""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib as mpl
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from chs_ocp.config.params import ModelParams
from chs_ocp.sim.results import Result, atomic_write_bytes

__all__ = ["STYLE", "figure_title", "mbc_colour", "new_figure", "save_png"]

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
