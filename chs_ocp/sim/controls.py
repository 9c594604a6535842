"""The time grid and the input schedule of the simulator (zero-order hold).

The output and control grid is ``t_k = k dt`` (:func:`time_grid`; the last interval is
shortened so that the grid ends at ``t_final``). The input is held constant on every interval,
whatever form ``controls`` takes (:data:`Controls`, :func:`control_schedule`):

- a constant vector ``(nu,)``;
- an array ``(n_steps, nu)``, row ``k`` applied on ``[t_k, t_{k+1})``;
- a callable controller ``u(t, x) -> (nu,)``, evaluated at the start of every interval
  (e.g. ``controller.step`` of an NMPC object).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = [
    "DEFAULT_DT",
    "Controls",
    "as_vector",
    "control_schedule",
    "is_real",
    "pad_controls",
    "time_grid",
]

DEFAULT_DT = 0.05
"""Default output and control interval [s]."""

Controls = np.ndarray | list | tuple | float | Callable[[float, np.ndarray], Any]


def is_real(value: Any) -> bool:
    """True for a real number (Python or NumPy), False for bools and everything else."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_
    )


def as_vector(value: Any, n: int, name: str) -> np.ndarray:
    """Return ``value`` as a float vector (n,); accepts (n,), (n, 1), (1, n), scalars if n = 1."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric vector of length {n}") from None
    if arr.size != n or arr.squeeze().ndim > 1:
        raise ValueError(f"{name} must have shape ({n},), got shape {arr.shape}")
    return arr.reshape(n).copy()


def time_grid(t_final: float, dt: float) -> np.ndarray:
    """Output and control grid of :func:`chs_ocp.sim.simulate.simulate`: ``t_k = k dt``, ending
    at ``t_final``.

    ``n_steps = ceil(t_final / dt)`` (a ratio within 1e-9 of an integer counts as that
    integer); the last interval is shortened to end at ``t_final``.

    Parameters
    ----------
    t_final, dt : float
        Final time and interval [s], both > 0.

    Returns
    -------
    numpy.ndarray, shape (n_steps + 1,)
        Grid [s].
    """
    ratio = t_final / dt
    nearest = round(ratio)
    n_steps = max(1, nearest) if math.isclose(ratio, nearest, rel_tol=1e-9) else math.ceil(ratio)
    grid = np.arange(n_steps + 1, dtype=float) * dt
    grid[-1] = t_final
    return grid


def control_schedule(
    controls: Controls, n_steps: int, nu: int
) -> tuple[Callable[[int, float, np.ndarray], np.ndarray], str]:
    """Turn ``controls`` into ``control_at(k, t_k, x_k) -> u_k`` (nu,) and a mode name.

    Parameters
    ----------
    controls : array_like or callable
        See the module docstring.
    n_steps : int
        Number of intervals of the grid.
    nu : int
        Number of inputs.

    Returns
    -------
    control_at : callable
        ``control_at(k, t_k [s], x_k (nx,)) -> u_k (nu,)``, a fresh array on every call.
    mode : str
        ``"callable"``, ``"array"`` or ``"constant"``.

    Raises
    ------
    ValueError
        For controls of the wrong shape or not finite; ``control_at`` raises it for a
        controller returning an input of the wrong shape.
    """
    if callable(controls):

        def from_controller(k: int, t: float, x: np.ndarray) -> np.ndarray:
            value = controls(t, x)
            try:
                return as_vector(value, nu, "the input returned by controls(t, x)")
            except ValueError as err:
                raise ValueError(f"{err} at t = {t:.6g} s") from None

        return from_controller, "callable"
    try:
        arr = np.asarray(controls, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"controls must be an array (nu,) or (n_steps, nu) or a callable u(t, x), "
            f"got {type(controls).__name__}"
        ) from None
    if not np.all(np.isfinite(arr)):
        raise ValueError("controls must be finite")
    if arr.ndim == 2 and arr.shape == (n_steps, nu):
        table = arr.copy()
        return (lambda k, t, x: table[k].copy()), "array"
    if arr.size == nu and arr.squeeze().ndim <= 1:
        const = arr.reshape(nu).copy()
        return (lambda k, t, x: const.copy()), "constant"
    raise ValueError(
        f"controls must have shape ({nu},) (constant) or ({n_steps}, {nu}) "
        f"(one row per interval), got shape {arr.shape}"
    )


def pad_controls(us: list[np.ndarray], n: int, nu: int) -> np.ndarray:
    """Inputs (n, nu) for n samples: the applied ones, the last one repeated (NaN if none)."""
    rows = list(us) if us else [np.full(nu, np.nan)]
    rows = rows + [rows[-1]] * (n - len(rows))
    return np.vstack(rows).reshape(n, nu)
