"""Figures of a floor estimation: the residuals, and the log replayed on the file's and on the
estimated floor (``chs-ocp estimate``)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from chs_ocp.estimate.fit import Estimate
from chs_ocp.sim.results import Result
from chs_ocp.viz.figure import mbc_colour, new_figure

__all__ = ["replay_figure", "residuals_figure"]

_GROUPS = (("X_", "Y_"), ("theta_",), ("theta_P_",), ("e_D_",))
_LABELS = ("position residual [m]", "heading residual [deg]", "pig angle residual [deg]",
           "dolly position residual [m]")
_DEGREES = (False, True, True, False)


def residuals_figure(est: Estimate) -> Figure:
    """Measured minus fitted, per channel group, against time, with the declared noise's
    +-2 sigma band; the title gives the estimate."""
    t, res, names = est.residuals()
    groups = [(label, deg, [k for k, n in enumerate(names)
                            if n.startswith(prefixes) and not (
                                prefixes == ("theta_",) and n.startswith("theta_P_"))])
              for prefixes, label, deg in zip(_GROUPS, _LABELS, _DEGREES, strict=True)]
    groups = [g for g in groups if g[2]]
    fig = new_figure((8.0, 1.9 * len(groups) + 1.0))
    axes = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (label, deg, columns) in zip(axes, groups, strict=True):
        factor = np.degrees(1.0) if deg else 1.0
        for k in columns:
            index = int(names[k].rsplit("_", 1)[1])
            style = "--" if names[k].startswith("Y_") else "-"
            ax.plot(t, res[:, k] * factor, style, color=mbc_colour(index), label=names[k])
        band = 2.0 * est.problem.sigmas[columns[0]] * factor
        ax.axhspan(-band, band, color="0.85", zorder=0, label="±2σ declared")
        ax.set_ylabel(label)
        ax.legend(loc="upper right", ncol=min(6, len(columns) + 1))
    axes[-1].set_xlabel("t [s]")
    parts = [f"{k.removeprefix('terrain.')} = {v:.4g} ± {s:.2g}"
             for k, v, s in zip(est.keys, est.values, est.std, strict=True)]
    fig.suptitle(f"floor estimate from {est.log.source}\n" + ", ".join(parts)
                 + f"\nresiduals / declared noise: {est.noise_ratio:.3g}"
                 + ("" if est.success else f"   (solve: {est.fit.status})"))
    return fig


def replay_figure(est: Estimate, on_file: Result, on_estimate: Result,
                  error: tuple[float, float]) -> Figure:
    """Top view of the logged positions and of the log's commands replayed from the fitted
    initial state on the model file's floor and on the estimated one; ``error``: the largest
    distance [m] of each replay from the logged positions."""
    fig = new_figure((8.0, 6.0))
    ax = fig.add_subplot()
    poses = est.log.poses
    for j in range(est.log.n_mbc):
        colour = mbc_colour(j + 1)
        ax.plot(poses[:, 3 * j], poses[:, 3 * j + 1], ".", ms=2.5, color=colour,
                label=f"MBC {j + 1} logged")
        for result, style, what in ((on_file, ":", "file floor"),
                                    (on_estimate, "-", "estimated floor")):
            ax.plot(result.x[:, 6 * j], result.x[:, 6 * j + 1], style, color=colour,
                    label=f"MBC {j + 1} replayed, {what}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.legend(loc="best", fontsize=7)
    ax.set_title("the log's commands replayed open loop from the fitted initial state\n"
                 f"largest position error: {error[0]:.3g} m on the file's floor, "
                 f"{error[1]:.3g} m on the estimated one")
    return fig
