"""The one error type of invalid input files (model files, scenario files, mine tables)."""

from __future__ import annotations

import os
import tomllib
from typing import Any

__all__ = ["InputFileError", "read_toml"]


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


def read_toml(path: str | os.PathLike, error: type[InputFileError] = InputFileError
              ) -> dict[str, Any]:
    """Parse a TOML file; undecodable text or bad TOML is an ``error`` naming the file.

    Raises
    ------
    OSError
        If the file cannot be opened (the caller names what it was looking for).
    InputFileError
        Of type ``error``: ``"<file>: not UTF-8 text ..."`` or ``"<file>: invalid TOML: ..."``.
    """
    source = os.fspath(path)
    with open(path, "rb") as handle:
        raw = handle.read()
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise error(source, "", f"not UTF-8 text (TOML files are UTF-8): {exc.reason} at "
                                f"byte {exc.start}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise error(source, "", f"invalid TOML: {exc}") from exc
