"""What a sweep varies: the ``[sweep]`` table, its command-line forms, and the cases they make.

Schema (a ``[sweep]`` table in a scenario file; every key optional)::

    [sweep]
    seed = 0                    # sweep seed: the sampled values and every case's seed
    samples = 200               # random draws of [sweep.sample] (required with it)
    timeout = 900.0             # [s] a case still running is stopped (SIGTERM) and recorded

    [sweep.grid]                # evenly spaced values, start and stop included
    "model.terrain.mu_y" = {start = 0.4, stop = 0.8, n = 5}

    [sweep.values]              # listed values (any TOML value)
    "mpc.prediction" = ["kinematic", "dynamic"]

    [sweep.sample]              # a distribution per key (drawn with the sweep seed)
    "model.terrain.friction_angle_deg" = "uniform(21, 33)"

    [sweep.link]                # a key that takes the value of a swept key in every case
    "mine.crosscut_width" = "mine.entry_width"

    [[sweep.cases]]             # listed cases: each a set of keys, an axis of its own
    "mpc.structure" = "centralized"
    [[sweep.cases]]
    "mpc.structure" = "centralized"
    "mpc.rti" = true

A **sweep file** (``problems/sweeps/*.toml``, :class:`SweepFile`) names a scenario file
instead of being one, so that one scenario can be swept in several ways::

    name = "robustness_map"     # default output directory results/<name>/
    scenario = "../crosscut_turn.toml"   # relative to the sweep file
    [set]                       # overrides of every case, as --set
    "mpc.t_final" = 120.0
    [sweep]                     # as above

Keys are dotted scenario keys as for ``--set`` (``model.*`` keys change the model, for an NMPC
the plant only). Command line: ``--grid key=start:stop:n``, ``--values key=a,b,c``,
``--sample key=dist(...)``, ``--link key=other``, ``--samples N``, ``--seed S``; a
command-line key replaces the file's entry for the same key.

Distributions (:class:`Distribution`): ``uniform(low, high)``, ``loguniform(low, high)``,
``normal(mean, std)``, ``truncnormal(mean, std, low, high)``, ``choice(v1, v2, ...)``.

Cases (:meth:`SweepSpec.cases`): the Cartesian product of the grid and value axes, in the order
declared (the file's first, then the command line's), then of the listed ``[[sweep.cases]]``
(for combinations that are not a product: a controller with its own options), each combined
with every one of the ``samples`` draws, so that every grid point sees the same random floors
(paired comparisons).
Every key's draws come from its own stream (the sweep seed and the key), so adding a key does
not change the draws of the others. A case's own seed (:attr:`Case.seed`, given to the run as
``mpc.noise.seed``) depends on the sweep seed and the draw only: the grid points of one draw
share their measurement noise too.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import os
import re
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator, model_validator

from chs_ocp.config.declare import (
    TABLE_CONFIG,
    RuleError,
    integer,
    option,
    problem_of,
    quantity,
    table,
)
from chs_ocp.config.errors import InputFileError, read_toml

__all__ = [
    "DISTRIBUTIONS",
    "MAX_CASES",
    "Case",
    "Distribution",
    "GridAxis",
    "SweepError",
    "SweepFile",
    "SweepSpec",
    "SweepSpecError",
    "SweepTable",
    "is_sweep_file",
    "load_sweep_file",
    "parse_distribution",
    "parse_grid",
    "parse_values",
    "plain_name",
]

MAX_CASES = 100_000
"""Most cases of one sweep (a limit on the table and on the scheduler's task graph)."""

_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)+|[A-Za-z_][A-Za-z0-9_]*")

DISTRIBUTIONS = {
    "uniform": "uniform(low, high): every value in [low, high) equally likely",
    "loguniform": "loguniform(low, high), 0 < low: log-uniform in [low, high)",
    "normal": "normal(mean, std), std > 0",
    "truncnormal": "truncnormal(mean, std, low, high): normal cut to [low, high]",
    "choice": "choice(v1, v2, ...): one of the values, each equally likely",
}
"""The distributions of ``[sweep.sample]`` and ``--sample``, with their arguments."""

_ARITY = {"uniform": 2, "loguniform": 2, "normal": 2, "truncnormal": 4}


class SweepSpecError(ValueError):
    """A sweep axis, value or distribution is invalid; the message names the key."""


class SweepError(InputFileError):
    """A sweep file, or a sweep's key or value, or the scheduler address, is invalid."""


def _toml_value(text: str) -> Any:
    """``text`` read as a TOML value, or the plain (stripped) string if it is not one."""
    try:
        return tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def _toml_list(text: str) -> list[Any]:
    """``a, b, c`` as a list of TOML values (``1, "x", [2, 3]``), or, if it is not TOML, the
    comma-separated items each read as :func:`_toml_value` (``kinematic, dynamic``)."""
    try:
        return list(tomllib.loads(f"v = [{text}]")["v"])
    except tomllib.TOMLDecodeError:
        return [_toml_value(item) for item in text.split(",")]


def check_key(key: str) -> str:
    """A sweep key: a dotted scenario key (``mpc.prediction``, ``model.terrain.mu_y``).

    Raises
    ------
    SweepSpecError
        If ``key`` is not a dotted name.
    """
    if not _KEY.fullmatch(key):
        raise SweepSpecError(f"sweep key {key!r}: not a dotted scenario key (e.g. "
                             f"model.terrain.mu_y or mpc.prediction)")
    return key


@dataclasses.dataclass(frozen=True)
class Distribution:
    """A distribution of ``[sweep.sample]``: its name and arguments (see :data:`DISTRIBUTIONS`).

    Attributes
    ----------
    name : str
        ``uniform``, ``loguniform``, ``normal``, ``truncnormal`` or ``choice``.
    args : tuple
        Its arguments: numbers (``choice``: any TOML values).
    """

    name: str
    args: tuple[Any, ...]

    def __post_init__(self) -> None:
        text = f"{self.name}({', '.join(map(repr, self.args))})"
        if self.name not in DISTRIBUTIONS:
            raise SweepSpecError(f"unknown distribution {self.name!r} in {text}; known: "
                                 f"{', '.join(DISTRIBUTIONS)}")
        if self.name == "choice":
            if not self.args:
                raise SweepSpecError(f"{text}: choice needs at least one value")
            return
        if len(self.args) != _ARITY[self.name]:
            raise SweepSpecError(f"{text}: expected {DISTRIBUTIONS[self.name]}")
        if not all(isinstance(a, int | float) and not isinstance(a, bool)
                   and math.isfinite(a) for a in self.args):
            raise SweepSpecError(f"{text}: the arguments must be finite numbers")
        low_high = {"uniform": (0, 1), "loguniform": (0, 1), "truncnormal": (2, 3)}
        if self.name in low_high:
            i, j = low_high[self.name]
            if not self.args[i] < self.args[j]:
                raise SweepSpecError(f"{text}: needs low < high")
        if self.name == "loguniform" and self.args[0] <= 0:
            raise SweepSpecError(f"{text}: needs low > 0")
        if self.name in ("normal", "truncnormal") and self.args[1] <= 0:
            raise SweepSpecError(f"{text}: needs std > 0")

    def __str__(self) -> str:
        return f"{self.name}({', '.join(map(str, self.args))})"

    def draw(self, rng: np.random.Generator, n: int) -> list[Any]:
        """``n`` independent draws (plain Python values, for TOML and JSON).

        Parameters
        ----------
        rng : numpy.random.Generator
            The key's stream.
        n : int
            Number of draws.
        """
        a = self.args
        if self.name == "choice":
            return [a[int(i)] for i in rng.integers(0, len(a), size=n)]
        if self.name == "uniform":
            values = rng.uniform(a[0], a[1], size=n)
        elif self.name == "loguniform":
            values = np.exp(rng.uniform(math.log(a[0]), math.log(a[1]), size=n))
        elif self.name == "normal":
            values = rng.normal(a[0], a[1], size=n)
        else:  # truncnormal: scipy's, with the bounds in standard units
            from scipy.stats import truncnorm

            mean, std, low, high = a
            values = truncnorm.rvs((low - mean) / std, (high - mean) / std, loc=mean,
                                   scale=std, size=n, random_state=rng)
        return [float(v) for v in np.atleast_1d(values)]


def parse_distribution(text: str, key: str = "") -> Distribution:
    """``"uniform(0.5, 0.9)"`` as a :class:`Distribution`.

    Raises
    ------
    SweepSpecError
        Naming ``key`` and the text, for an unknown distribution or bad arguments.
    """
    where = f"sweep key {key!r}: " if key else ""
    match = re.fullmatch(r"\s*([A-Za-z_]\w*)\s*\((.*)\)\s*", text)
    if match is None:
        raise SweepSpecError(f"{where}{text!r} is not a distribution such as uniform(0.5, 0.9); "
                             f"known: {', '.join(DISTRIBUTIONS)}")
    name, args = match.group(1), match.group(2).strip()
    try:
        return Distribution(name, tuple(_toml_list(args)) if args else ())
    except SweepSpecError as exc:
        raise SweepSpecError(f"{where}{exc}") from None


def _split_option(option: str, item: str) -> tuple[str, str]:
    key, sep, text = item.partition("=")
    if not sep or not key.strip() or not text.strip():
        raise SweepSpecError(f"{option} {item!r}: expected key=..., e.g. "
                             f"{option} model.terrain.mu_y=" +
                             {"--grid": "0.4:0.8:5", "--values": "0.4,0.6",
                              "--sample": "'uniform(0.4, 0.8)'",
                              "--link": "model.terrain.mu_x"}[option])
    return check_key(key.strip()), text.strip()


def parse_grid(item: str) -> tuple[str, GridAxis]:
    """``--grid key=start:stop:n`` as ``(key, GridAxis)``.

    Raises
    ------
    SweepSpecError
        Naming the key: not three numbers, ``n < 1``, ``n`` not an integer.
    """
    key, text = _split_option("--grid", item)
    parts = [_toml_value(p) for p in text.split(":")]
    if len(parts) != 3:
        raise SweepSpecError(f"--grid {item!r}: expected key=start:stop:n, e.g. "
                             f"{key}=0.4:0.8:5")
    try:
        return key, GridAxis(start=parts[0], stop=parts[1], n=parts[2])
    except ValidationError as exc:
        problem = problem_of(exc, GridAxis)
        raise SweepSpecError(f"--grid {key}: {problem.keys[0]} {problem.detail}") from None


def parse_values(item: str) -> tuple[str, list[Any]]:
    """``--values key=a,b,c`` as ``(key, [a, b, c])`` (TOML values, or plain strings)."""
    key, text = _split_option("--values", item)
    return key, _toml_list(text)


def parse_sample(item: str) -> tuple[str, Distribution]:
    """``--sample key=dist(...)`` as ``(key, Distribution)``."""
    key, text = _split_option("--sample", item)
    return key, parse_distribution(text, key)


# --------------------------------------------------------------------------------------------
# the declared table
# --------------------------------------------------------------------------------------------


class GridAxis(BaseModel):
    """One grid axis: ``n`` evenly spaced values from ``start`` to ``stop`` (both included)."""

    model_config = ConfigDict(**TABLE_CONFIG, frozen=True)

    start: float = quantity("unit of the key", "first value")
    stop: float = quantity("unit of the key", "last value (= start when n = 1)")
    n: int = integer("number of values", ge=1, le=10_000)

    def values(self) -> list[float]:
        """The axis values (plain floats)."""
        return [round(float(v), 12) for v in np.linspace(self.start, self.stop, self.n)]


def _check_keys(keys: Iterable[str]) -> None:
    """Every key a dotted scenario key (:func:`check_key`; its ``SweepSpecError`` is a
    ``ValueError``, which a validator of the declarations below reports with the field)."""
    for key in keys:
        check_key(key)


class SweepTable(BaseModel):
    """What ``chs-ocp sweep`` varies: grid axes, listed values and sampled keys, each a dotted
    scenario key as for ``--set`` (``model.*`` for model keys); the cases are every grid point
    with every draw (:mod:`chs_ocp.runs.sweep_table`)."""

    model_config = ConfigDict(**TABLE_CONFIG, frozen=True)

    seed: int = integer("sweep seed: the sampled values and every case's seed", ge=0,
                        le=2**32 - 1, default=0)
    samples: int | None = integer("random draws of [sweep.sample] (required with it)", ge=1,
                                  le=MAX_CASES, default=None)
    timeout: float | None = quantity("s", "a case still running after this is stopped "
                                          "(SIGTERM) and recorded as timed out", gt=0.0,
                                     le=7 * 86400.0, default=None)
    grid: dict[str, GridAxis] = table("dotted key -> {start, stop, n}", default_factory=dict)
    values: dict[str, list[Any]] = table("dotted key -> list of values", default_factory=dict)
    sample: dict[str, str] = table("dotted key -> distribution, e.g. 'uniform(0.5, 0.9)'",
                                   default_factory=dict)
    link: dict[str, str] = table("dotted key -> the swept key whose value it takes",
                                 default_factory=dict)
    cases: list[dict[str, Any]] = table("listed cases, each a table of dotted keys and "
                                        "values", default_factory=list)

    @field_validator("grid", "sample", "link")
    @classmethod
    def _keys(cls, mapping: dict[str, Any]) -> dict[str, Any]:
        _check_keys(mapping)
        return mapping

    @field_validator("values")
    @classmethod
    def _lists(cls, mapping: dict[str, list[Any]]) -> dict[str, list[Any]]:
        _check_keys(mapping)
        for key, values in mapping.items():
            if not values:
                raise ValueError(f"sweep key {key!r}: no values")
        return mapping

    @field_validator("sample")
    @classmethod
    def _distributions(cls, mapping: dict[str, str]) -> dict[str, str]:
        for key, text in mapping.items():
            parse_distribution(text, key)
        return mapping

    @field_validator("cases")
    @classmethod
    def _listed_keys(cls, listed: list[dict[str, Any]]) -> list[dict[str, Any]]:
        for i, case in enumerate(listed):
            if not case:
                raise ValueError(f"case {i + 1} has no keys")
            try:
                _check_keys(case)
            except SweepSpecError as exc:
                raise ValueError(f"case {i + 1}: {exc}") from None
        return listed

    @field_validator("link")
    @classmethod
    def _linked_to_keys(cls, mapping: dict[str, str]) -> dict[str, str]:
        _check_keys(mapping.values())
        return mapping

    @model_validator(mode="after")
    def _samples_with_sample(self) -> SweepTable:
        if self.sample and self.samples is None:
            raise RuleError("samples", "missing key (required with [sweep.sample])")
        tables = {"grid": self.grid, "values": self.values, "sample": self.sample,
                  "link": self.link}
        for name, mapping in tables.items():
            for other, keys in tables.items():
                if other > name and (twice := sorted(set(mapping) & set(keys))):
                    raise RuleError(f"{other}.{twice[0]}", f"also in [sweep.{name}]: a key "
                                    "is swept once")
        return self


def plain_name(cls: type, name: str) -> str:
    """Validator of a file's ``name``: letters, digits, ``_``, ``-``, ``.`` (a directory
    name under ``results/``); the scenario file's and the sweep file's."""
    if not _NAME.fullmatch(name):
        raise ValueError(f"must be a plain name (letters, digits, '_', '-', '.'), got "
                         f"{name!r}")
    return name


_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


class SweepFile(BaseModel):
    """A sweep file: a scenario file, the overrides of every case, and what varies."""

    model_config = ConfigDict(**TABLE_CONFIG, frozen=True)

    name: str = option("plain name (letters, digits, '_', '-', '.'); default output "
                       "directory results/<name>/")
    description: str = option("free text", default="")
    scenario: str = option("the scenario file, relative to the sweep file")
    set: dict[str, Any] = table("dotted key -> value of every case, as --set",
                                default_factory=dict)
    sweep: SweepTable = table("what varies")

    _plain_name = field_validator("name")(plain_name)

    @field_validator("set")
    @classmethod
    def _set_keys(cls, mapping: dict[str, Any]) -> dict[str, Any]:
        _check_keys(mapping)
        return mapping


def is_sweep_file(path: str | os.PathLike) -> bool:
    """The file is a sweep file (it names a ``scenario``), not a scenario file. An unreadable
    file is not (the scenario loader reports it)."""
    try:
        data = read_toml(path)
    except (OSError, InputFileError):
        return False
    return "scenario" in data and "run" not in data


def load_sweep_file(path: str | os.PathLike) -> tuple[SweepFile, Path]:
    """A validated sweep file and its scenario file (resolved against the sweep file's folder).

    Raises
    ------
    SweepError
        Naming the file and the key: bad TOML, unknown or missing keys, bad values, a scenario
        file that does not exist.
    """
    source = os.fspath(path)
    data = read_toml(path, SweepError)
    try:
        table = SweepFile.model_validate(data)
    except ValidationError as exc:
        problem = problem_of(exc, SweepFile)
        raise SweepError(source, problem.keys[0], problem.detail) from None
    scenario = Path(os.path.normpath(Path(path).parent / table.scenario))
    if not scenario.is_file():
        raise SweepError(source, "scenario", f"scenario file not found: {scenario}")
    return table, scenario


# --------------------------------------------------------------------------------------------
# the cases
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Case:
    """One run of a sweep.

    Attributes
    ----------
    index : int
        Position in the sweep (0-based).
    values : dict
        Dotted key -> value of every swept key (grid, listed and sampled).
    sample : int or None
        Which draw of the samples (None without ``[sweep.sample]``).
    seed : int
        The case's seed (module docstring), for ``mpc.noise.seed``.
    """

    index: int
    values: dict[str, Any]
    sample: int | None
    seed: int


def _stream(seed: int, key: str) -> np.random.Generator:
    """The random stream of one sampled key (independent of the other keys)."""
    digest = int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([seed, digest]))


def case_seed(seed: int, sample: int | None) -> int:
    """The seed of the cases of draw ``sample`` (of every case without samples) [0, 2**31)."""
    sequence = np.random.SeedSequence([seed, 0 if sample is None else sample + 1])
    return int(sequence.generate_state(1)[0] & 0x7FFFFFFF)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """The axes of a sweep and how to sample (see the module docstring).

    Attributes
    ----------
    axes : tuple of (str, tuple)
        Grid and value axes, in order: ``(key, values)``.
    sample : tuple of (str, Distribution)
        Sampled keys.
    samples : int or None
        Number of draws (None: no sampled keys).
    seed : int
        Sweep seed.
    timeout : float or None
        Seconds after which a case is stopped.
    link : tuple of (str, str)
        ``(key, source)``: ``key`` takes the value of the swept key ``source``.
    listed : tuple of dict
        Listed cases (``[[sweep.cases]]``): each a dict of dotted keys and values.
    """

    axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    sample: tuple[tuple[str, Distribution], ...] = ()
    samples: int | None = None
    seed: int = 0
    timeout: float | None = None
    link: tuple[tuple[str, str], ...] = ()
    listed: tuple[dict[str, Any], ...] = ()

    def __post_init__(self) -> None:
        keys = [k for k, _ in self.axes] + [k for k, _ in self.sample]
        keys += [k for k in self._listed_keys() if any(k == j for j in keys)]
        for key, source in self.link:
            if source not in keys:
                raise SweepSpecError(f"sweep key {key!r}: linked to {source!r}, which is not "
                                     "swept")
        keys += [k for k, _ in self.link]
        repeated = sorted({k for k in keys if keys.count(k) > 1})
        if repeated:
            raise SweepSpecError(f"sweep key {repeated[0]!r}: given twice (a key is a grid, "
                                 "a list of values or a distribution, once)")
        if not keys and not self.listed:
            raise SweepSpecError("nothing to sweep: give a [sweep] table with grid, values "
                                 "or sample keys, or --grid / --values / --sample")
        if self.sample and self.samples is None:
            raise SweepSpecError("--samples N is needed with sampled keys (--sample or "
                                 "[sweep.sample])")
        if self.samples is not None and self.samples < 1:
            raise SweepSpecError(f"--samples must be >= 1, got {self.samples}")
        if self.samples is not None and not self.sample:
            raise SweepSpecError(f"--samples {self.samples}: no key is sampled (--sample or "
                                 "[sweep.sample])")
        if not 0 <= self.seed < 2**32:
            raise SweepSpecError(f"--seed must be in [0, 2**32), got {self.seed}")
        if self.count > MAX_CASES:
            raise SweepSpecError(f"the sweep has {self.count} cases, more than {MAX_CASES}")

    def _listed_keys(self) -> list[str]:
        return list(dict.fromkeys(k for case in self.listed for k in case))

    @property
    def keys(self) -> list[str]:
        """Every swept key: axes, listed, sampled, linked."""
        return [k for k, _ in self.axes] + self._listed_keys() + \
            [k for k, _ in self.sample] + [k for k, _ in self.link]

    @property
    def count(self) -> int:
        """Number of cases."""
        return (math.prod(len(v) for _, v in self.axes) * max(1, len(self.listed))
                * (self.samples or 1))

    @classmethod
    def build(cls, table: SweepTable | None = None, *, grid: Sequence[str] = (),
              values: Sequence[str] = (), sample: Sequence[str] = (),
              link: Sequence[str] = (), samples: int | None = None, seed: int | None = None,
              timeout: float | None = None) -> SweepSpec:
        """The sweep of a ``[sweep]`` table and the command line's options over it.

        Parameters
        ----------
        table : SweepTable, optional
            The scenario's ``[sweep]``.
        grid, values, sample, link : sequence of str
            ``--grid``, ``--values``, ``--sample`` and ``--link`` items (:func:`parse_grid`
            etc.).
        samples, seed, timeout : optional
            ``--samples``, ``--seed``, ``--timeout`` (over the table's).

        Raises
        ------
        SweepSpecError
            Naming the key or option.
        """
        table = table or SweepTable()
        entries: dict[str, Any] = {}
        for key, axis in table.grid.items():
            entries[key] = tuple(axis.values())
        for key, listed in table.values.items():
            entries[key] = tuple(listed)
        for key, text in table.sample.items():
            entries[key] = parse_distribution(text, key)
        given: set[str] = set()
        for key, found in [*map(parse_grid, grid), *map(parse_values, values),
                           *map(parse_sample, sample)]:
            if key in given:
                raise SweepSpecError(f"sweep key {key!r}: given twice on the command line")
            given.add(key)
            entries.pop(key, None)  # the command line's replaces the file's
            if isinstance(found, GridAxis):
                entries[key] = tuple(found.values())
            else:
                entries[key] = found if isinstance(found, Distribution) else tuple(found)
        links = dict(table.link)
        for item in link:
            key, source = _split_option("--link", item)
            links[key] = check_key(source)
        return cls(
            listed=tuple(dict(case) for case in table.cases),
            link=tuple(links.items()),
            axes=tuple((k, v) for k, v in entries.items() if not isinstance(v, Distribution)),
            sample=tuple((k, v) for k, v in entries.items() if isinstance(v, Distribution)),
            samples=table.samples if samples is None else samples,
            seed=table.seed if seed is None else seed,
            timeout=table.timeout if timeout is None else timeout,
        )

    def draws(self) -> list[dict[str, Any]]:
        """The sampled values: one dict per draw (an empty dict without sampled keys)."""
        if not self.sample:
            return [{}]
        columns = {key: dist.draw(_stream(self.seed, key), self.samples or 1)
                   for key, dist in self.sample}
        return [{key: column[i] for key, column in columns.items()}
                for i in range(self.samples or 1)]

    def cases(self) -> list[Case]:
        """Every case, grid points outer, draws inner (module docstring)."""
        draws = self.draws()
        keys = [k for k, _ in self.axes]
        out = []
        for point, listed in itertools.product(itertools.product(*(v for _, v in self.axes)),
                                               self.listed or ({},)):
            for d, drawn in enumerate(draws):
                sample = d if self.sample else None
                values = {**dict(zip(keys, point, strict=True)), **listed, **drawn}
                values.update({key: values[source] for key, source in self.link})
                out.append(Case(len(out), values, sample, case_seed(self.seed, sample)))
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description (for ``sweep.json``)."""
        return {"axes": {k: list(v) for k, v in self.axes},
                "sample": {k: str(d) for k, d in self.sample},
                "link": dict(self.link), "listed": [dict(c) for c in self.listed],
                "samples": self.samples, "seed": self.seed, "timeout_s": self.timeout,
                "cases": self.count}
