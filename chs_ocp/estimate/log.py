"""A logged run of a train, as the estimator reads it: times, track-speed commands, measured
poses and, optionally, pig angles and dolly positions.

Two sources:

* a result directory of the project (``result.npz``: any run kind with a time series; the
  poses are the plant's states, the pig angles and dolly positions its outputs);
* a CSV file of field data, one row per sample, with the columns (N MBCs, ``i = 1..N``):

  ============================  ====  ============================================
  column                        unit  meaning
  ============================  ====  ============================================
  ``t``                         s     sample time, strictly increasing
  ``X_i``, ``Y_i``              m     position of the geometric centre of MBC i
  ``theta_i``                   rad   heading of MBC i
  ``VtR_i``, ``VtL_i``          m/s   track-speed commands, held until the next row
  ``theta_P_i`` (optional)      rad   heading of pig i (i = 1..N-1)
  ``e_D_k`` (optional)          m     dolly k on MBC k (k = 2..N)
  ============================  ====  ============================================

  Other columns are ignored. The commands of the last row are not used.

Headings are unwrapped on loading, so that a log may wrap them into (-pi, pi].
"""

from __future__ import annotations

import csv
import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chs_ocp.config.errors import InputFileError
from chs_ocp.physics.chain_names import input_names
from chs_ocp.sim.results import Result, load_result

__all__ = ["LogError", "RunLog", "load_log", "log_from_result", "pose_names"]


class LogError(InputFileError):
    """A log that cannot be used: ``"<source>: column '<column>': <detail>"`` (``"<source>:
    <detail>"`` without a column)."""

    def __init__(self, source: str, column: str, detail: str) -> None:
        super().__init__(source, column, detail)
        where = f"{source}: column '{column}'" if column else source
        self.args = (f"{where}: {detail}",)


def pose_names(n_mbc: int) -> tuple[str, ...]:
    """``X_1, Y_1, theta_1, X_2, ...``: the measured pose columns, in state order."""
    return tuple(f"{s}_{i}" for i in range(1, n_mbc + 1) for s in ("X", "Y", "theta"))


@dataclass(frozen=True)
class RunLog:
    """A logged run (module docstring).

    Attributes
    ----------
    t : numpy.ndarray, shape (K,)
        Sample times [s], strictly increasing.
    u : numpy.ndarray, shape (K - 1, 2N)
        Track-speed commands held on ``[t_k, t_k+1)`` [m/s], columns ``VtR_1, VtL_1, ...``.
    poses : numpy.ndarray, shape (K, 3N)
        Measured ``X_i, Y_i, theta_i`` [m, m, rad] (headings unwrapped).
    pig_angles : numpy.ndarray or None, shape (K, N-1)
        Measured pig headings [rad], if logged.
    dollies : numpy.ndarray or None, shape (K, N-1)
        Measured dolly positions ``e_D`` [m], if logged.
    source : str
        Where the log was read from.
    """

    t: np.ndarray
    u: np.ndarray
    poses: np.ndarray
    pig_angles: np.ndarray | None = None
    dollies: np.ndarray | None = None
    source: str = ""

    @property
    def n_mbc(self) -> int:
        """Number of MBCs N."""
        return self.poses.shape[1] // 3

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` [s]."""
        return float(self.t[-1] - self.t[0])

    def moving(self, distance: float) -> RunLog:
        """The log from the last sample before an MBC has moved ``distance`` [m] from its
        first logged position (the whole log if none does)."""
        start = self.poses[0]
        moved = np.zeros(self.t.size, dtype=bool)
        for j in range(self.n_mbc):
            moved |= np.hypot(self.poses[:, 3 * j] - start[3 * j],
                              self.poses[:, 3 * j + 1] - start[3 * j + 1]) > distance
        if not moved.any():
            return self
        first = max(0, int(np.argmax(moved)) - 1)
        return self.window(float(self.t[first]), float(self.t[-1]))

    def window(self, start: float, stop: float) -> RunLog:
        """The samples with ``start <= t <= stop`` [s]."""
        keep = np.flatnonzero((self.t >= start) & (self.t <= stop))
        first, last = int(keep[0]), int(keep[-1]) + 1

        def cut(a):
            return None if a is None else a[first:last]

        return RunLog(self.t[first:last], self.u[first:last - 1], self.poses[first:last],
                      cut(self.pig_angles), cut(self.dollies), self.source)


def _checked(source: str, t: np.ndarray, u: np.ndarray, columns: dict[str, np.ndarray],
             n_mbc: int) -> RunLog:
    """A :class:`RunLog` from named columns, with one-line errors naming the source."""
    if t.size < 3:
        raise LogError(source, "t", f"has {t.size} samples; a log needs at least 3")
    optional = {f"theta_P_{i}" for i in range(1, n_mbc)} | {f"e_D_{k}" for k in
                                                            range(2, n_mbc + 1)}
    used = {name: values for name, values in columns.items()
            if name in pose_names(n_mbc) or name in optional}
    for name, values in {"t": t, **used}.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            at = "" if name == "t" else f" (t = {t[bad[0]]:.6g} s)"
            raise LogError(source, name, f"is not a finite number in row {int(bad[0]) + 1}{at}")
    bad_u = np.argwhere(~np.isfinite(u))
    if bad_u.size:
        row, column = (int(v) for v in bad_u[0])
        raise LogError(source, input_names(n_mbc)[column], f"is not a finite number in row "
                                                           f"{row + 1} (t = {t[row]:.6g} s)")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0])
        raise LogError(source, "t", f"is not strictly increasing: row {k + 2} "
                                    f"(t = {t[k + 1]:.6g} s) follows t = {t[k]:.6g} s")
    poses = np.column_stack([columns[name] for name in pose_names(n_mbc)])
    poses[:, 2::3] = np.unwrap(poses[:, 2::3], axis=0)
    links = range(1, n_mbc)
    pigs = [columns.get(f"theta_P_{i}") for i in links]
    dollies = [columns.get(f"e_D_{i + 1}") for i in links]
    pig_angles = None
    if links and all(p is not None for p in pigs):  # on the branch of the MBC behind
        behind = poses[:, 5::3]  # theta_{i+1}
        pig_angles = behind + np.angle(np.exp(1j * (np.column_stack(pigs) - behind)))
    dolly_positions = (np.column_stack(dollies) if links and all(d is not None for d in dollies)
                       else None)
    return RunLog(t, u, poses, pig_angles, dolly_positions, source)


def _n_mbc(source: str, names) -> int:
    """N from the pose columns present: ``X_1 .. X_N`` with none missing."""
    n = 0
    while f"X_{n + 1}" in names:
        n += 1
    if n == 0:
        raise LogError(source, "X_1", "missing: a log needs the columns t, X_i, Y_i, theta_i, "
                                      "VtR_i, VtL_i (i = 1..N)")
    for name in (*pose_names(n), *input_names(n)):
        if name not in names:
            raise LogError(source, name, f"missing: a log of {n} MBCs needs it")
    return n


def log_from_result(result: Result | str | os.PathLike) -> RunLog:
    """The log of a run (a :class:`chs_ocp.sim.results.Result` or its directory): its plant
    poses, track speeds, and its pig-angle and dolly outputs where it has them."""
    if isinstance(result, Result):
        path = result.metadata.get("scenario", {}).get("name") or "<result>"
    else:
        path = Path(result)
        try:
            result = load_result(path)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise LogError(str(path), "", f"not a readable result directory ({exc})") from None
    names = (*result.state_names, *result.input_names, *result.output_names)
    n = _n_mbc(str(path), names)
    columns = {name: result.state(name) for name in pose_names(n)}
    for name in result.output_names:
        if name.startswith(("theta_P_", "e_D_")):
            columns[name] = np.asarray(result.outputs[name], dtype=float)
    u = np.column_stack([result.input(name) for name in input_names(n)])[: result.t.size - 1]
    return _checked(str(path), np.asarray(result.t, dtype=float), u, columns, n)


def _log_from_csv(path: Path) -> RunLog:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise LogError(str(path), "", f"cannot be read: {exc}") from None
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    if not lines:
        raise LogError(str(path), "t", "missing: the file has no header row")
    header = [name.strip() for name in next(csv.reader(lines[:1]))]
    if "t" not in header:
        raise LogError(str(path), "t", "missing: the header row has no column 't'")
    rows = list(csv.reader(lines[1:]))
    for number, cells in enumerate(rows, start=1):
        if len(cells) != len(header):
            raise LogError(str(path), "", f"row {number} has {len(cells)} cells, the header "
                                          f"{len(header)}")
    n = _n_mbc(str(path), header)
    optional = {f"theta_P_{i}" for i in range(1, n)} | {f"e_D_{k}" for k in range(2, n + 1)}
    used = {"t", *pose_names(n), *input_names(n), *(optional & set(header))}
    columns = {}
    for k, name in enumerate(header):  # only the columns used; others may hold anything
        if name not in used:
            continue
        values = np.empty(len(rows))
        for number, cells in enumerate(rows, start=1):
            cell = cells[k].strip()
            try:
                values[number - 1] = float(cell) if cell else math.nan
            except ValueError:
                raise LogError(str(path), name, f"row {number}: {cell!r} is not a "
                                                "number") from None
        columns[name] = values
    u = np.column_stack([columns[name] for name in input_names(n)])[:-1]
    return _checked(str(path), columns["t"], u, columns, n)


def load_log(path: str | os.PathLike) -> RunLog:
    """Read a log: a result directory (or its ``result.npz``) or a CSV file.

    Raises
    ------
    LogError
        Missing file or column, a cell that is not a number, a NaN, or times that do not
        increase: one line naming the file and the column or row.
    """
    path = Path(path)
    if path.is_dir() or path.name == "result.npz":
        return log_from_result(path if path.is_dir() else path.parent)
    if not path.is_file():
        raise LogError(str(path), "file", "does not exist (expected a result directory or a "
                                          "CSV file)")
    return _log_from_csv(path)
