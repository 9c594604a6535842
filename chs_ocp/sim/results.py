"""Result objects and their files: NPZ arrays + strict JSON summary, written atomically.

Every run (simulation, OCP, NMPC, linearization) returns a :class:`Result`. ``save(directory)``
writes two files into ``directory`` (created if needed):

``result.npz``
    Arrays ``t`` (n,), ``x`` (n, nx), ``u`` (n or n-1, nu) and every named output (n,) under
    its own name. Plain NumPy ``.npy`` members in a deflated zip, readable with
    ``numpy.load(path, allow_pickle=False)``. The bytes depend only on the arrays (fixed zip
    timestamps), so saving the same result twice gives identical files.
``summary.json``
    ``format``, ``format_version``, ``kind``, ``success``, ``message``, ``cost``,
    ``metrics``, ``stats``, ``metadata`` (with ``metadata["software"]`` =
    :func:`software_versions` added at save time if absent), ``state_names``,
    ``input_names``, ``output_names`` and ``arrays`` (name -> shape). Strict JSON (RFC 8259):
    see :func:`to_jsonable` for the conversions, in particular NaN and +-inf are written as
    ``null``.

Each file is written to a temporary file in the same directory and moved into place with
``os.replace``, so a reader never sees a half-written file; ``summary.json`` is written last.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import io
import json
import math
import os
import platform
import tempfile
import zipfile
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ARRAYS_FILE",
    "SUMMARY_FILE",
    "Result",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_npz",
    "load_result",
    "software_versions",
    "to_jsonable",
]

ARRAYS_FILE = "result.npz"
SUMMARY_FILE = "summary.json"
FORMAT = "chs-ocp result"
FORMAT_VERSION = 1

_RESERVED = ("t", "x", "u")
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)
_PACKAGES = {
    "chs_ocp": "chs-ocp",
    "casadi": "casadi",
    "numpy": "numpy",
    "scipy": "scipy",
    "matplotlib": "matplotlib",
    "control": "control",
}


@dataclass
class Result:
    """Time series and bookkeeping of one run.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times [s].
    x : ndarray, shape (n, nx)
        States at ``t`` (SI units, radians), columns named by ``state_names``.
    u : ndarray, shape (n, nu) or (n - 1, nu)
        Inputs; row ``k`` is the input held on ``[t_k, t_{k+1})``. Simulations store n rows
        (the last repeats the last applied input).
    state_names, input_names : tuple of str
        Labels of the columns of ``x`` and ``u``.
    outputs : dict of str to ndarray, shape (n,)
        Named outputs at the samples (e.g. ``F_R_1`` [N]). Names ``t``, ``x``, ``u`` are
        reserved.
    success : bool
        Whether the run reached its end without failure or event.
    message : str
        Why it stopped, if not successful (or solver remarks).
    cost : float or None
        Objective value (OCP, NMPC), None for simulations.
    stats : dict
        Solver statistics and timings (JSON-able values, see :func:`to_jsonable`).
    metadata : dict
        Model parameters, model file, scenario, mine geometry, software versions, ...
    metrics : dict
        Scalar figures of merit filled by the run or later analysis (e.g.
        ``min_clearance_m``).
    kind : str
        ``"simulation"``, ``"ocp"``, ``"mpc"`` or ``"linearization"``.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    outputs: dict[str, np.ndarray] = field(default_factory=dict)
    success: bool = True
    message: str = ""
    cost: float | None = None
    stats: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    kind: str = "simulation"

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t)
        self.x = np.asarray(self.x)
        self.u = np.asarray(self.u)
        self.state_names = tuple(self.state_names)
        self.input_names = tuple(self.input_names)
        self.outputs = {str(k): np.asarray(v) for k, v in self.outputs.items()}
        if self.t.ndim != 1:
            raise ValueError(f"Result.t must have shape (n,), got {self.t.shape}")
        n = self.t.shape[0]
        nx, nu = len(self.state_names), len(self.input_names)
        if self.x.shape != (n, nx):
            raise ValueError(f"Result.x must have shape (n, nx) = ({n}, {nx}), got {self.x.shape}")
        if self.u.ndim != 2 or self.u.shape[1] != nu or self.u.shape[0] not in (n, n - 1):
            raise ValueError(
                f"Result.u must have shape ({n}, {nu}) or ({n - 1}, {nu}), got {self.u.shape}"
            )
        for name, value in self.outputs.items():
            if name in _RESERVED:
                raise ValueError(f"Result.outputs: the name {name!r} is reserved for an array")
            if value.ndim < 1 or value.shape[0] != n:
                raise ValueError(
                    f"Result.outputs[{name!r}] must have {n} samples, got shape {value.shape}"
                )

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of the outputs, in order."""
        return tuple(self.outputs)

    def state(self, name: str) -> np.ndarray:
        """Time series (n,) of the state ``name`` (e.g. ``"theta_1"``)."""
        return self.x[:, _index(self.state_names, name, "state")]

    def input(self, name: str) -> np.ndarray:
        """Time series (n,) or (n - 1,) of the input ``name`` (e.g. ``"VtR_1"``)."""
        return self.u[:, _index(self.input_names, name, "input")]

    def save(self, directory: str | os.PathLike) -> Path:
        """Write ``result.npz`` and ``summary.json`` into ``directory`` (created if needed).

        Parameters
        ----------
        directory : str or path-like
            Output directory, e.g. ``results/crosscut_turn``.

        Returns
        -------
        Path
            The directory.
        """
        path = Path(directory)
        path.mkdir(parents=True, exist_ok=True)
        arrays = {"t": self.t, "x": self.x, "u": self.u, **self.outputs}
        metadata = dict(self.metadata)
        metadata.setdefault("software", software_versions())
        summary = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "kind": self.kind,
            "success": bool(self.success),
            "message": self.message,
            "cost": self.cost,
            "metrics": self.metrics,
            "stats": self.stats,
            "metadata": metadata,
            "state_names": self.state_names,
            "input_names": self.input_names,
            "output_names": self.output_names,
            "arrays": {name: value.shape for name, value in arrays.items()},
        }
        # convert first: a summary that cannot be stored fails before any file is written
        text = _dumps(summary, "summary")
        atomic_write_npz(path / ARRAYS_FILE, **arrays)
        atomic_write_bytes(path / SUMMARY_FILE, text.encode("utf-8"))
        return path


def load_result(directory: str | os.PathLike) -> Result:
    """Read a result written by :meth:`Result.save`.

    Parameters
    ----------
    directory : str or path-like
        Directory holding ``result.npz`` and ``summary.json``.

    Returns
    -------
    Result
        Arrays identical to the saved ones; dicts as stored in JSON (tuples become lists,
        non-finite floats None).
    """
    path = Path(directory)
    summary_path, arrays_path = path / SUMMARY_FILE, path / ARRAYS_FILE
    for required in (summary_path, arrays_path):
        if not required.is_file():
            raise FileNotFoundError(f"{required} not found: not a saved chs-ocp result")
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    if not isinstance(summary, dict):
        raise ValueError(f"{summary_path}: not a chs-ocp summary (a JSON "
                         f"{type(summary).__name__}, not an object)")
    if summary.get("format") != FORMAT or summary.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{summary_path}: unsupported format {summary.get('format')!r} version "
            f"{summary.get('format_version')!r} (expected {FORMAT!r} {FORMAT_VERSION})"
        )
    with np.load(arrays_path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    return Result(
        t=arrays["t"],
        x=arrays["x"],
        u=arrays["u"],
        state_names=tuple(summary["state_names"]),
        input_names=tuple(summary["input_names"]),
        outputs={name: arrays[name] for name in summary["output_names"]},
        success=summary["success"],
        message=summary["message"],
        cost=summary["cost"],
        stats=summary["stats"],
        metadata=summary["metadata"],
        metrics=summary["metrics"],
        kind=summary["kind"],
    )


def software_versions() -> dict[str, str]:
    """Versions of Python, the platform and the packages a result depends on.

    Returns
    -------
    dict of str to str
        Keys ``python``, ``platform``, ``chs_ocp``, ``casadi``, ``numpy``, ``scipy``,
        ``matplotlib``, ``control``; ``"not installed"`` for a missing package.
    """
    versions = {"python": platform.python_version(), "platform": platform.platform()}
    for key, dist in _PACKAGES.items():
        try:
            versions[key] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            versions[key] = "not installed"
    return versions


def to_jsonable(obj: Any, where: str = "value") -> Any:
    """Convert ``obj`` into values that strict JSON can hold.

    Conversions: NumPy scalars -> Python scalars; arrays, tuples, sets -> lists; NaN and
    +-inf -> None (JSON has no non-finite numbers); paths -> str; enums -> their value;
    dataclass instances -> dicts; dict keys -> str.

    Parameters
    ----------
    obj : Any
        Value to convert.
    where : str
        Name used in the error message, e.g. ``"stats"``.

    Returns
    -------
    Any
        Nested dicts, lists, str, int, float, bool and None.

    Raises
    ------
    TypeError
        For anything else, naming where in ``obj`` it was found.
    """
    if obj is None or isinstance(obj, str | bool):
        return obj
    if isinstance(obj, Enum):
        return to_jsonable(obj.value, where)
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item(), where)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, f"{where}[{k!r}]") for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), where)
    if isinstance(obj, list | tuple | set | frozenset):
        items = sorted(obj, key=repr) if isinstance(obj, set | frozenset) else obj
        return [to_jsonable(v, f"{where}[{i}]") for i, v in enumerate(items)]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj), where)
    raise TypeError(f"{where}: cannot store a value of type {type(obj).__name__!r} in JSON")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same directory, then
    ``os.replace``); the file gets mode 0o644. Returns the path."""
    target = Path(path)
    tmp = None
    try:  # the temporary file made inside: a stop signal leaves none behind
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise
    return target


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as strict, indented JSON (see :func:`to_jsonable`) atomically."""
    return atomic_write_bytes(path, _dumps(obj).encode("utf-8"))


def atomic_write_npz(path: str | os.PathLike, /, **arrays: Any) -> Path:
    """Write ``arrays`` as a deterministic ``.npz`` file atomically.

    Same members as ``numpy.savez_compressed`` (``<name>.npy``, deflated), but with fixed zip
    timestamps so that equal arrays give equal bytes; object arrays are refused (no pickle).
    """
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with archive.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asarray(value), allow_pickle=False)
    return atomic_write_bytes(path, buffer.getvalue())


def _dumps(obj: Any, where: str = "value") -> str:
    """Strict JSON text of ``obj`` (after :func:`to_jsonable`), indented, newline-terminated."""
    return json.dumps(to_jsonable(obj, where), indent=2, allow_nan=False) + "\n"


def _index(names: tuple[str, ...], name: str, what: str) -> int:
    """Position of ``name`` in ``names``; KeyError listing the known names otherwise."""
    try:
        return names.index(name)
    except ValueError:
        raise KeyError(f"unknown {what} {name!r}; known: {', '.join(names)}") from None
