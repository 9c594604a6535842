"""Separating lines between the predicted bodies of the train and the mine's obstacles.

The NMPC (:mod:`chs_ocp.mpc_nlp`) keeps every body clear of the pillars by constraining its
four corners to the far side of a line that separates it from each nearby obstacle. The lines
come from the separating-axis test (SAT) of :mod:`chs_ocp.clearance`, evaluated numerically on
the shifted previous plan every control period: among the obstacle's outward edge normals and
the body's inward edge normals the axis of largest gap. Since both are convex, a body whose
corners all lie beyond such a line is clear of that obstacle: the constraint is conservative,
smooth in the poses and cheap (four affine-in-position rows per body and obstacle).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from chs_ocp.clearance import polygon_edges

__all__ = ["UNUSED_PLANE", "Obstacle", "obstacle", "separating_planes"]

UNUSED_PLANE = (0.0, 0.0, -1.0e3)
"""A separating line that every point satisfies (``0 . c >= -1000``): an unused slot."""


class Obstacle(NamedTuple):
    """A convex obstacle with its edges (computed once).

    Attributes
    ----------
    vertices : numpy.ndarray, shape (m, 2)
        Counter-clockwise vertices [m].
    normals : numpy.ndarray, shape (m, 2)
        Outward unit edge normals.
    offsets : numpy.ndarray, shape (m,)
        ``normal . vertex`` of every edge [m].
    """

    vertices: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray


def obstacle(vertices) -> Obstacle:
    """An :class:`Obstacle` from a convex counter-clockwise polygon (m, 2) [m]."""
    v = np.asarray(vertices, dtype=float)
    normals, offsets = polygon_edges(v)
    return Obstacle(v, normals, offsets)


def separating_planes(corners: np.ndarray, obstacles: Sequence[Obstacle],
                      n_planes: int) -> tuple[np.ndarray, np.ndarray]:
    """Separating lines between predicted bodies and their nearest convex obstacles.

    For every body and obstacle, the separating axis of largest gap among the obstacle's
    outward edge normals and the body's inward edge normals (the SAT of
    :mod:`chs_ocp.clearance`): the line ``n . c = h`` with ``h = max over the obstacle of n .
    v``. A body whose corners all satisfy ``n . c >= h`` is clear of that obstacle.

    Parameters
    ----------
    corners : numpy.ndarray, shape (K, B, 4, 2)
        Counter-clockwise body corners at the nodes [m].
    obstacles : sequence of Obstacle
        The convex obstacles (:func:`obstacle`).
    n_planes : int
        Lines kept per body and node: those of the nearest obstacles (smallest gap); unused
        slots are ``(0, 0, -1000)``.

    Returns
    -------
    planes : numpy.ndarray, shape (K, B, n_planes, 3)
        ``[n_x, n_y, h]``.
    gaps : numpy.ndarray, shape (K, B)
        SAT gap to the nearest obstacle (a lower bound of the clearance; negative:
        penetrating) [m].
    """
    c = np.asarray(corners, dtype=float)
    shape = c.shape[:2]
    planes = np.empty((*shape, n_planes, 3))
    planes[...] = UNUSED_PLANE
    if not len(obstacles):
        return planes, np.full(shape, np.inf)
    edge = np.roll(c, -1, axis=2) - c
    inward = np.stack([-edge[..., 1], edge[..., 0]], axis=-1)
    inward /= np.linalg.norm(inward, axis=-1, keepdims=True)  # (K, B, 4, 2)
    gaps, lines = [], []
    for vertices, normals, offsets in obstacles:
        # obstacle normals: (K, B, E)
        gap_o = np.min(np.einsum("kbcd,ed->kbce", c, normals), axis=2) - offsets
        # body normals: axis a = inward normal of the body (from the obstacle to the body)
        h_b = np.max(np.einsum("kbad,vd->kbav", inward, vertices), axis=-1)
        gap_b = np.min(np.einsum("kbad,kbcd->kbac", inward, c), axis=-1) - h_b
        axes = np.concatenate([np.broadcast_to(normals, (*shape, *normals.shape)), inward],
                              axis=2)
        heights = np.concatenate([np.broadcast_to(offsets, (*shape, offsets.size)), h_b],
                                 axis=2)
        all_gaps = np.concatenate([gap_o, gap_b], axis=2)
        best = np.argmax(all_gaps, axis=2)[..., None]
        gaps.append(np.take_along_axis(all_gaps, best, axis=2)[..., 0])
        lines.append(np.concatenate(
            [np.take_along_axis(axes, best[..., None], axis=2)[:, :, 0],
             np.take_along_axis(heights, best, axis=2)], axis=-1))
    gaps_all = np.stack(gaps, axis=-1)  # (K, B, O)
    lines_all = np.stack(lines, axis=2)  # (K, B, O, 3)
    nearest = np.argsort(gaps_all, axis=-1)[..., :n_planes]
    chosen = np.take_along_axis(lines_all, nearest[..., None], axis=2)
    planes[:, :, : chosen.shape[2]] = chosen
    return planes, np.min(gaps_all, axis=-1)


