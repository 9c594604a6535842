"""Linear models on disk: MATLAB ``.mat`` and JSON files of a labelled ``StateSpace``.

:func:`save_linear_model` writes both files atomically, with the operating point and
metadata; :func:`load_linear_model` reads the JSON file back into a labelled system.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import control
import numpy as np
import scipy.io

from chs_ocp.sim.results import atomic_write_bytes, atomic_write_json, to_jsonable

__all__ = ["load_linear_model", "save_linear_model"]


def save_linear_model(
    sys: control.StateSpace,
    stem: str | os.PathLike,
    x0,
    u0,
    metadata: dict | None = None,
) -> tuple[Path, Path]:
    """Write a linear model to ``<stem>.mat`` (MATLAB, scipy.io) and ``<stem>.json``.

    Parameters
    ----------
    sys : control.StateSpace
        The model (``dt = 0`` continuous time).
    stem : str or path-like
        Path without suffix; the directory is created.
    x0 : array_like, shape (n,)
        Operating-point state, in the coordinates of ``sys``.
    u0 : array_like, shape (m,)
        Operating-point input [m/s].
    metadata : dict, optional
        JSON-able extras (trim, model parameters); stored in the JSON file only.

    Returns
    -------
    tuple of Path
        The ``.mat`` and ``.json`` files (each written atomically).

    Notes
    -----
    Both files hold ``A, B, C, D, dt, state_names, input_names, output_names, x0, u0``; in
    the ``.mat`` file the names are cell arrays of strings.
    """
    base = Path(stem)
    base.parent.mkdir(parents=True, exist_ok=True)
    dt = 0.0 if sys.isctime() else float(sys.dt)
    data = {
        "A": np.asarray(sys.A), "B": np.asarray(sys.B),
        "C": np.asarray(sys.C), "D": np.asarray(sys.D), "dt": dt,
        "x0": np.asarray(x0, dtype=float), "u0": np.asarray(u0, dtype=float),
    }
    names = {"state_names": sys.state_labels, "input_names": sys.input_labels,
             "output_names": sys.output_labels}
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {**data, **{k: np.array(v, dtype=object) for k, v in names.items()}})
    mat = atomic_write_bytes(base.with_suffix(".mat"), buffer.getvalue())
    record = {"name": sys.name, **data, **names, "metadata": metadata or {}}
    path = atomic_write_json(base.with_suffix(".json"), to_jsonable(record))
    return mat, path


def load_linear_model(path: str | os.PathLike) -> tuple[control.StateSpace, dict]:
    """Read a ``.json`` file of :func:`save_linear_model`.

    Parameters
    ----------
    path : str or path-like
        The JSON file.

    Returns
    -------
    sys : control.StateSpace
        The labelled system.
    record : dict
        Everything in the file (``x0``, ``u0``, ``metadata``, ...).
    """
    record = json.loads(Path(path).read_text())
    dt = record["dt"] or 0
    matrices = [np.array(record[k], dtype=float).reshape(shape) for k, shape in (
        ("A", (len(record["state_names"]),) * 2),
        ("B", (len(record["state_names"]), len(record["input_names"]))),
        ("C", (len(record["output_names"]), len(record["state_names"]))),
        ("D", (len(record["output_names"]), len(record["input_names"]))),
    )]
    sys = control.ss(*matrices, dt, states=record["state_names"], inputs=record["input_names"],
                     outputs=record["output_names"], name=record["name"])
    return sys, record
