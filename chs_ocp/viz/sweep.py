"""Figures of a sweep's table: maps over two swept keys, curves over one, plots of samples.

:func:`plot_sweep` draws, from the table (one row per case, :mod:`chs_ocp.sweep.table`), for
every metric of :data:`SWEEP_METRICS` that the cases report:

- ``map_<metric>.png``: a heat map over the first two numeric swept keys with more than one
  value, one panel per combination of the other swept keys (e.g. the prediction), every cell
  labelled with its value; with samples, the mean over the draws (for ``success``, the share
  of the draws that succeeded); cells without a value are blank; the minimum clearance is
  red below 0 (a body inside a pillar) and green above;
- ``curve_<metric>.png``: with one numeric swept key, the metric over it, one curve per
  combination of the other keys;
- ``samples_<metric>.png``: with sampled keys, the metric of every case over each numeric
  sampled key, green where the case succeeded, red where not;
- ``violin.png``: with sampled keys, the spread of every metric, one violin per combination
  of the grid and value keys.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.colors import TwoSlopeNorm

from chs_ocp.viz.figure import new_figure, save_png

__all__ = ["SWEEP_METRICS", "plot_sweep"]

SWEEP_METRICS = {
    "success": ("success", "RdYlGn", True),
    "min_clearance_m": ("minimum clearance [m]", "RdYlGn", True),
    "final_time_s": ("minimum time [s]", "viridis_r", False),
    "rms_lateral_offset_m.max": ("RMS lateral offset, worst MBC [m]", "viridis_r", False),
    "plan_rms_error_m.max": ("RMS distance from the plan, worst MBC [m]", "viridis_r", False),
    "plan_end_reached_s": ("time to the plan's end [s]", "viridis_r", False),
    "time_at_traction_limit_s": ("time at a traction limit [s]", "viridis_r", False),
    "solve_time_s.median": ("median NMPC solve time [s]", "viridis_r", False),
    "wall_s": ("wall time of the case [s]", "viridis_r", False),
}
"""Metric column -> (label, colour map, higher is better)."""

_MAX_PANELS = 12


def _numeric(column: Any) -> bool:
    values = [v for v in column if v is not None]
    return bool(values) and all(isinstance(v, int | float) and not isinstance(v, bool)
                                for v in values)


def _values(frame: Any, metric: str) -> np.ndarray:
    """The metric as floats (booleans as 0/1; missing as NaN)."""
    if metric not in frame.columns:
        return np.full(len(frame), np.nan)
    out = np.full(len(frame), np.nan)
    for i, v in enumerate(frame[metric]):
        if isinstance(v, bool | np.bool_):
            out[i] = float(v)
        elif isinstance(v, int | float | np.number) and v is not None:
            out[i] = float(v)
    if metric == "success":  # a case that did not run has no success value
        out[np.asarray(frame["status"] == "not_run")] = np.nan
    return out


def _metrics(frame: Any) -> list[str]:
    return [m for m in SWEEP_METRICS if np.isfinite(_values(frame, m)).any()]


def _unique(frame: Any, key: str) -> list[Any]:
    seen: list[Any] = []
    for v in frame[key]:
        if v not in seen:
            seen.append(v)
    return sorted(seen) if _numeric(seen) else seen


def _short(key: str) -> str:
    return key.rsplit(".", 1)[-1]


def _panels(frame: Any, keys: Sequence[str]) -> list[tuple[str, np.ndarray]]:
    """``(title, row mask)`` per combination of ``keys`` (the whole table without keys)."""
    if not keys:
        return [("", np.ones(len(frame), dtype=bool))]
    out = []
    for combo in itertools.product(*(_unique(frame, k) for k in keys)):
        mask = np.ones(len(frame), dtype=bool)
        for key, value in zip(keys, combo, strict=True):
            mask &= np.asarray([v == value for v in frame[key]])
        if mask.any():
            out.append((", ".join(f"{_short(k)} = {v}" for k, v in zip(keys, combo,
                                                                      strict=True)), mask))
    return out[:_MAX_PANELS]


def _grid_keys(frame: Any, axes: Sequence[str]) -> tuple[list[str], list[str]]:
    """The numeric swept keys with more than one value, and the other swept keys."""
    varied = [k for k in axes if k in frame.columns and len(_unique(frame, k)) > 1]
    numeric = [k for k in varied if _numeric(frame[k])]
    return numeric, [k for k in varied if k not in numeric[:2]]


def _map(frame: Any, metric: str, x: str, y: str, facets: list[str], out: Path) -> Path:
    label, cmap, _ = SWEEP_METRICS[metric]
    values = _values(frame, metric)
    xs, ys = _unique(frame, x), _unique(frame, y)
    panels = _panels(frame, facets)
    cols = min(len(panels), 3)
    rows = math.ceil(len(panels) / cols)
    fig = new_figure((4.2 * cols + 0.8, 3.4 * rows + 0.4))
    axs = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    finite = values[np.isfinite(values)]
    vmin, vmax = (0.0, 1.0) if metric == "success" else (finite.min(), finite.max())
    if vmin == vmax:
        vmin, vmax = vmin - 0.5, vmax + 0.5
    norm = None
    if metric == "min_clearance_m" and vmin < 0.0 < vmax:  # red inside the pillars
        norm = TwoSlopeNorm(vcenter=0.0, vmin=vmin, vmax=vmax)
        vmin = vmax = None
    image = None
    for ax, (title, mask) in zip(axs, panels, strict=False):
        cells = np.full((len(ys), len(xs)), np.nan)
        for j, yv in enumerate(ys):
            for i, xv in enumerate(xs):
                sel = mask & np.asarray([v == xv for v in frame[x]]) & \
                    np.asarray([v == yv for v in frame[y]])
                vals = values[sel]
                vals = vals[np.isfinite(vals)]
                if vals.size:
                    cells[j, i] = vals.mean()
                    ax.text(i, j, f"{cells[j, i]:.3g}", ha="center", va="center", fontsize=7)
        image = ax.imshow(cells, origin="lower", cmap=cmap, vmin=vmin, vmax=vmax, norm=norm,
                          aspect="auto")
        ax.set_xticks(range(len(xs)), [f"{v:.4g}" for v in xs], rotation=45)
        ax.set_yticks(range(len(ys)), [f"{v:.4g}" for v in ys])
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.grid(False)
        ax.set_title(title)
    for ax in axs[len(panels):]:
        ax.set_visible(False)
    if image is not None:
        fig.colorbar(image, ax=axs[: len(panels)].tolist(), label=label)
    fig.suptitle(f"{label} over {_short(x)} x {_short(y)}"
                 + (" (mean over the draws)" if "sample" in frame and
                    frame["sample"].notna().any() else ""))
    return save_png(fig, out / f"map_{metric}.png")


def _curve(frame: Any, metric: str, x: str, facets: list[str], out: Path) -> Path:
    label, _, _ = SWEEP_METRICS[metric]
    values = _values(frame, metric)
    fig = new_figure((6.0, 3.8))
    ax = fig.subplots()
    xs = np.asarray([float(v) for v in frame[x]])
    for title, mask in _panels(frame, facets):
        order = np.argsort(xs[mask])
        ax.plot(xs[mask][order], values[mask][order], "o-", label=title or None)
    ax.set_xlabel(x)
    ax.set_ylabel(label)
    if facets:
        ax.legend()
    ax.set_title(f"{label} over {_short(x)}")
    return save_png(fig, out / f"curve_{metric}.png")


def _samples(frame: Any, metric: str, sampled: list[str], out: Path) -> Path:
    label, _, _ = SWEEP_METRICS[metric]
    values = _values(frame, metric)
    success = np.asarray([bool(v) for v in frame["success"]])
    fig = new_figure((3.6 * len(sampled) + 0.6, 3.4))
    axs = np.atleast_1d(fig.subplots(1, len(sampled), squeeze=False)).ravel()
    for ax, key in zip(axs, sampled, strict=True):
        xs = np.asarray([float(v) for v in frame[key]])
        for ok, colour, name in ((True, "tab:green", "succeeded"), (False, "tab:red",
                                                                     "did not succeed")):
            sel = success == ok
            ax.plot(xs[sel], values[sel], "o", ms=3.5, alpha=0.7, color=colour,
                    label=f"{name} ({sel.sum()})")
        ax.set_xlabel(key)
        ax.set_ylabel(label)
    axs[0].legend()
    fig.suptitle(f"{label} of {len(frame)} cases")
    return save_png(fig, out / f"samples_{metric}.png")


def _violins(frame: Any, metrics: list[str], facets: list[str], out: Path) -> Path | None:
    metrics = [m for m in metrics if m != "success"]
    if not metrics:
        return None
    panels = _panels(frame, facets)
    fig = new_figure((3.2 * len(metrics) + 0.6, 3.6))
    axs = np.atleast_1d(fig.subplots(1, len(metrics), squeeze=False)).ravel()
    for ax, metric in zip(axs, metrics, strict=True):
        values = _values(frame, metric)
        data = [values[mask][np.isfinite(values[mask])] for _, mask in panels]
        spots = [i + 1 for i, d in enumerate(data) if d.size >= 2]
        if spots:
            ax.violinplot([data[i - 1] for i in spots], positions=spots, showmedians=True)
        for i, d in enumerate(data):
            ax.plot(np.full(d.size, i + 1.0), d, "k.", ms=2, alpha=0.4)
        ax.set_xticks(range(1, len(panels) + 1), [t or "all" for t, _ in panels],
                      rotation=20)
        ax.set_ylabel(SWEEP_METRICS[metric][0])
    fig.suptitle(f"spread over the draws ({len(frame)} cases)")
    return save_png(fig, out / "violin.png")


def plot_sweep(frame: Any, axes: Sequence[str], sampled: Sequence[str],
               out_dir: str | Path) -> list[Path]:
    """Draw the figures of a sweep's table into ``out_dir`` (module docstring).

    Parameters
    ----------
    frame : pandas.DataFrame
        The table (:meth:`chs_ocp.sweep.table.SweepResult.frame`).
    axes : sequence of str
        The grid and value keys.
    sampled : sequence of str
        The sampled keys.
    out_dir : str or Path
        Where the PNG files go.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    metrics = _metrics(frame)
    numeric, others = _grid_keys(frame, axes)
    files: list[Path] = []
    for metric in metrics:
        if len(numeric) >= 2:
            files.append(_map(frame, metric, numeric[0], numeric[1], others, out))
        elif len(numeric) == 1:
            files.append(_curve(frame, metric, numeric[0], others, out))
        numeric_sampled = [k for k in sampled if _numeric(frame[k])]
        if numeric_sampled:
            files.append(_samples(frame, metric, numeric_sampled, out))
    if sampled:
        violin = _violins(frame, metrics, [k for k in axes if len(_unique(frame, k)) > 1],
                          out)
        files += [violin] if violin is not None else []
    return files
