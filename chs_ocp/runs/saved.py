"""A saved run: its model rebuilt from the summary, and its summary as a text table."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from chs_ocp.config.errors import InputFileError
from chs_ocp.config.model_file import params_from_dict
from chs_ocp.physics.model import Model, ModelOptions
from chs_ocp.sim.results import SUMMARY_FILE, Result

__all__ = ["format_value", "saved_model", "saved_options", "summary_table"]


def saved_model(result: Result, directory: Path) -> Model:
    """The model of a saved result, rebuilt from the parameters stored in its summary."""
    metadata = result.metadata
    if "model" not in metadata:
        raise InputFileError(str(directory / SUMMARY_FILE), "metadata.model", "missing")
    params = params_from_dict(metadata["model"],
                              source=str(metadata.get("model_file", "<summary>")))
    return Model(params=params, options=saved_options(metadata, directory))


def saved_options(metadata: dict, directory: Path) -> ModelOptions:
    """The model options stored in ``metadata["model_options"]`` (defaults if absent).

    Lists (JSON) become tuples (e.g. ``tail_rail``); keys the current
    :class:`chs_ocp.physics.chain.ChainOptions` does not know are ignored.
    """
    stored = metadata.get("model_options")
    if stored is None:
        return ModelOptions()
    if not isinstance(stored, dict):
        raise InputFileError(str(directory / SUMMARY_FILE), "metadata.model_options",
                             f"must be a table, got {type(stored).__name__}")
    known = {f.name for f in dataclasses.fields(ModelOptions)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in stored.items() if k in known}
    try:
        return ModelOptions(**values)
    except (TypeError, ValueError) as exc:
        raise InputFileError(str(directory / SUMMARY_FILE), "metadata.model_options",
                             str(exc)) from exc


def format_value(value: Any) -> str:
    """Numbers with 4 significant digits, lists element-wise, None as '-'."""
    if isinstance(value, list):
        return ", ".join(format_value(v) for v in value)
    if isinstance(value, bool) or value is None:
        return "-" if value is None else str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def summary_table(result: Result, directory: Path) -> str:
    """The summary of a run as an aligned two-column text table.

    Parameters
    ----------
    result : Result
        A run (fresh or loaded).
    directory : Path
        Where its files are.

    Returns
    -------
    str
        Rows: directory, scenario, model, kind, success, message, the main solver
        statistics, then every metric.
    """
    scenario = result.metadata.get("scenario") or {}
    stats = result.stats
    rows: list[tuple[str, Any]] = [
        ("directory", str(directory)),
        ("scenario", scenario.get("name")),
        ("model", result.metadata.get("model_name")),
        ("kind", result.kind),
        ("success", result.success),
        ("message", result.message or "-"),
        *((key, stats[key]) for key in ("method", "stop_reason", "n_intervals", "wall_time_s",
                                        "real_time_factor") if key in stats),
        *result.metrics.items(),
    ]
    width = max(len(key) for key, _ in rows)
    return "\n".join(f"{key:<{width}}  {format_value(value)}" for key, value in rows)
