"""The table of a sweep: one row per case, written as CSV and Parquet, read back for ``show``.

Beside it, ``sweep_summary.json``: the counts per status and the failure rates with their
Clopper-Pearson intervals (:meth:`SweepResult.failure_rates`).

Columns, in order: ``case`` (index), ``key`` (the case directory ``cases/<key>``), one column
per swept key (named by the dotted key, e.g. ``model.terrain.mu_y``), ``sample``, ``seed``,
``status``, ``success``, ``message``, ``exit_code``, ``wall_s``, ``kind``, ``cost``, then every
scalar metric of the case's summary (:func:`chs_ocp.sweep.execute.flat_metrics`; a metric
named as one of the columns before it gets the prefix ``metric.``, e.g. an NMPC's own
``metric.success``). A case that
did not run (an interrupted sweep) has status ``not_run`` and empty metrics.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from chs_ocp.sim.results import atomic_write_bytes, atomic_write_json
from chs_ocp.sweep.cases import CASES_DIR, CaseTask, case_label
from chs_ocp.sweep.execute import read_record
from chs_ocp.viz.sweep import plot_sweep

__all__ = ["CSV_FILE", "PARQUET_FILE", "SUMMARY_FILE", "SWEEP_FILE", "SweepResult", "load_sweep"]

CSV_FILE = "table.csv"
PARQUET_FILE = "table.parquet"
SUMMARY_FILE = "sweep_summary.json"
"""Counts per status and failure rates with their intervals (:meth:`SweepResult.failure_rates`)."""
SWEEP_FILE = "sweep.json"
"""The sweep's description (scenario, overrides, axes, every case's values and key)."""

_FIXED = ("sample", "seed", "status", "success", "message", "exit_code", "wall_s", "kind",
          "cost")


@dataclasses.dataclass
class SweepResult:
    """The cases of a sweep and their records.

    Attributes
    ----------
    directory : Path
        The sweep's output directory.
    cases : list of dict
        Per case (in order): ``index, key, values, sample, seed``.
    records : dict of int to dict
        The record of every case that ran (:func:`chs_ocp.sweep.execute.case_record`).
    axes : list of str
        The grid and value keys, in order.
    sampled : list of str
        The sampled keys.
    """

    directory: Path
    cases: list[Any]
    records: dict[int, dict[str, Any]]
    axes: list[str] = dataclasses.field(default_factory=list)
    sampled: list[str] = dataclasses.field(default_factory=list)

    def __post_init__(self) -> None:
        self.cases = [_case_entry(c) for c in self.cases]

    @property
    def keys(self) -> list[str]:
        """The swept keys, in order."""
        return list(dict.fromkeys(k for case in self.cases for k in case["values"]))

    def rows(self) -> list[dict[str, Any]]:
        """One row per case (module docstring)."""
        rows = []
        for case in self.cases:
            record = self.records.get(case["index"]) or {
                "status": "not_run", "success": False, "message": "not run", "metrics": {}}
            row: dict[str, Any] = {"case": case["index"], "key": case["key"],
                                   **dict.fromkeys(self.keys), **case["values"]}
            row.update({name: record.get(name) for name in _FIXED})
            row.update({"sample": case["sample"], "seed": case["seed"]})
            for name, value in (record.get("metrics") or {}).items():
                row[f"metric.{name}" if name in row else name] = value  # (an NMPC's "success")
            rows.append(row)
        return rows

    def frame(self) -> Any:
        """The table as a ``pandas.DataFrame`` (one row per case)."""
        import pandas as pd

        return pd.DataFrame(self.rows())

    def counts(self) -> dict[str, int]:
        """Number of cases per status (``not_run`` for those without a record)."""
        out: dict[str, int] = {}
        for row in self.rows():
            out[row["status"]] = out.get(row["status"], 0) + 1
        return out

    def failure_rates(self, confidence: float = 0.95) -> list[dict[str, Any]]:
        """The share of the cases that did not succeed, with its Clopper-Pearson interval:
        over all cases that ran, and per combination of the grid and value keys when there
        are samples (each combination over its draws).

        Returns
        -------
        list of dict
            ``group`` (``"all"`` or ``"key=value, ..."``), ``cases``, ``failed``,
            ``failure_rate``, ``ci_low``, ``ci_high``, ``confidence``.
        """
        from scipy.stats import binomtest

        ran = [r for r in self.rows() if r["status"] != "not_run"]
        groups: dict[str, list[dict[str, Any]]] = {"all": ran}
        varied = [k for k in self.axes if len({repr(r[k]) for r in ran}) > 1]
        if self.sampled and varied:
            for row in ran:
                name = ", ".join(f"{k}={row[k]}" for k in varied)
                groups.setdefault(name, []).append(row)
        out = []
        for name, rows in groups.items():
            if not rows:
                continue
            failed = sum(not r["success"] for r in rows)
            ci = binomtest(failed, len(rows)).proportion_ci(confidence, method="exact")
            out.append({"group": name, "cases": len(rows), "failed": failed,
                        "failure_rate": failed / len(rows), "ci_low": float(ci.low),
                        "ci_high": float(ci.high), "confidence": confidence})
        return out

    def write(self) -> list[Path]:
        """Write ``table.csv`` and ``table.parquet`` (atomically) and the figures
        (:func:`chs_ocp.viz.sweep.plot_sweep`). Returns the files written."""
        frame = self.frame()
        stored = frame.copy()
        for column in stored.columns:  # Parquet needs one type per column
            if stored[column].dtype == object:
                stored[column] = stored[column].map(_text)
        csv = atomic_write_bytes(self.directory / CSV_FILE,
                                 stored.to_csv(index=False).encode())
        parquet = atomic_write_bytes(self.directory / PARQUET_FILE,
                                     stored.to_parquet(index=False))
        summary = atomic_write_json(self.directory / SUMMARY_FILE, {
            "cases": len(self.cases), "counts": self.counts(),
            "failure_rates": self.failure_rates()})
        return [csv, parquet, summary,
                *plot_sweep(frame, self.axes, self.sampled, self.directory)]

    def label(self, index: int) -> str:
        """The swept values of case ``index`` in short."""
        return case_label(self.cases[index]["values"])


def _text(value: Any) -> Any:
    """Object columns as text (None stays None): Parquet columns hold one type."""
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, float) and value != value:  # NaN from pandas
        return None
    return json.dumps(value) if isinstance(value, list | dict) else str(value)


def _case_entry(case: Any) -> dict[str, Any]:
    if isinstance(case, CaseTask):
        return {"index": case.case.index, "key": case.key, "values": case.case.values,
                "sample": case.case.sample, "seed": case.case.seed}
    return dict(case)


def load_sweep(directory: str | os.PathLike) -> SweepResult:
    """A sweep's result from its directory: ``sweep.json`` and every ``cases/<key>/case.json``.

    Raises
    ------
    ValueError
        If the directory holds no readable ``sweep.json``.
    """
    out = Path(directory)
    try:
        description = json.loads((out / SWEEP_FILE).read_text())
        cases = description["cases"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{out}: not a readable chs-ocp sweep ({exc})") from exc
    records = {}
    for case in cases:
        record = read_record(out / CASES_DIR / case["key"])
        if record is not None and record.get("key") == case["key"]:
            records[case["index"]] = record
    sweep = description.get("sweep") or {}
    return SweepResult(out, cases, records, axes=list(sweep.get("axes") or {}),
                       sampled=list(sweep.get("sample") or {}))
