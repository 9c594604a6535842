"""The one error type of invalid input files (model files, scenario files, mine tables)."""

from __future__ import annotations

__all__ = ["InputFileError"]


class InputFileError(ValueError):
    """An input file (or a mapping read from one) holds an invalid value.

    The message is ``"<source>: key '<key>': <detail>"`` (``"<source>: <detail>"`` for
    whole-file problems such as bad TOML, where ``key`` is empty). Subclasses:
    :class:`chs_ocp.config.model_file.ModelFileError`, :class:`chs_ocp.runs.scenario.ScenarioError`,
    :class:`chs_ocp.mine.layout.MineError`.

    Parameters
    ----------
    source : str
        File (or pseudo-file such as ``"<dict>"``) the offending value came from, e.g.
        ``"models/x.toml (override)"`` or ``"problems/x.toml (--set)"``.
    key : str
        Dotted key of the offending value (``""`` for whole-file problems).
    detail : str
        What is wrong, with the unit where there is one.
    """

    def __init__(self, source: str, key: str, detail: str) -> None:
        self.source = source
        self.key = key
        self.detail = detail
        where = f"{source}: key '{key}'" if key else source
        super().__init__(f"{where}: {detail}")
