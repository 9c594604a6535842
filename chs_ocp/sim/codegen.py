"""Compiled code, cached: C generated from CasADi Functions, compiled once, reused by every run.

:func:`compiled` turns a ``casadi.Function`` into a drop-in replacement (same name, input and
output names, sparsity) that runs compiled C instead of CasADi's virtual machine (VM);
:func:`compiled_nlpsol` does the same for the derivative functions of an NLP solver.

Cache
    Directory: ``$CHS_OCP_CACHE`` if set, else ``$XDG_CACHE_HOME/chs-ocp``, else
    ``~/.cache/chs-ocp``. One entry per library, ``<cache>/<key>/<name>.so``, where ``key`` is
    the sha256 of the generated C source, the compiler command and flags, the compiler's
    version and target, and the CasADi version: any change gives a new entry, never a stale
    library. (The loader caches libraries by path, so different code must have different
    paths: hence one directory per key.) Entries are never removed; they are a few hundred
    kB each (delete the directory to clear the cache).
Concurrency
    A library is built in a private temporary directory inside its entry and moved into place
    with :func:`os.replace`, an atomic rename on POSIX: another process sees no library or a
    complete one, never a half-written file. Two processes that miss at the same time both
    compile (the same bytes) and the later rename wins; one that has already loaded the
    earlier file keeps its mapping (the old inode lives while it is mapped). There is no lock
    file: a race costs duplicate work only, and a lock would bring stale locks (a killed
    process, network file systems) for little gain.
Derivatives
    ``casadi.external`` finds the derivatives compiled into the same library by name. With
    ``derivatives=True`` the library also holds ``fwd1_<name>``, the forward directional
    derivative, from which CasADi assembles exact Jacobians column by column (what the
    Newton iterations of cvodes, idas and collocation need). On the 3-MBC dynamics this
    Jacobian cost 0.22 ms against 0.24 ms for the full ``jac_<name>`` function, which
    compiled in 75 s against 10 s with ``fwd1_`` (gcc -O1). There are no second derivatives
    (CasADi raises if they are asked for). CasADi's finite differences (``enable_fd``) were
    tried instead and rejected: cvodes failed at rest on the one-MBC model (NaN states after
    difference Jacobians across the 1e-4 m/s friction smoothing).
Fallbacks
    No C compiler (``$CC``, ``cc``, ``gcc``, ``clang``): a :class:`CodegenWarning` (once) and
    the function unchanged. A cache directory that cannot be written: a
    :class:`CodegenWarning` (once, one line naming the directory and ``CHS_OCP_CACHE``) and a
    private temporary directory for this process. A compiler that fails:
    :class:`CompileError` (the caller decides; the simulator falls back to the VM).
Messages
    The logger ``chs_ocp.sim.codegen``: INFO before a compilation (operations and the
    expected wait) and after it (the time taken); DEBUG on a cache hit.

Default flags ``-O1``: on the 3-MBC dynamics with its forward derivative
(``benchmarks/bench_codegen.py``, gcc 12, a loaded 2-core machine) -O0, -O1 and -O2 compile
in 3.3, 13.9 and 16.1 s (9.6 s at -O1 on a quiet machine), and the Jacobian then costs 0.51,
0.34 and 0.35 ms (1.8 ms in the VM): -O2 buys nothing, -O0 is 1.5 times slower.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import logging
import os
import shlex
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

from chs_ocp.sim.interrupt import interruptible

__all__ = [
    "CACHE_ENV",
    "DEFAULT_FLAGS",
    "CodegenWarning",
    "CompileError",
    "cache_directory",
    "compiled",
    "compiled_nlpsol",
    "find_compiler",
]

CACHE_ENV = "CHS_OCP_CACHE"
"""Environment variable naming the cache directory."""

DEFAULT_FLAGS = ("-O1",)
"""Optimization flags of the compiler (see the module docstring for the measurement)."""

_SHARED = ("-fPIC", "-shared")
_LINK = ("-lm",)
_FORMAT = "1"
"""Version of the cache layout: part of every key."""

_NLPSOL_DERIVATIVES = {
    "ipopt": {"grad_f": "nlp_grad_f", "jac_g": "nlp_jac_g", "hess_lag": "nlp_hess_l"},
    "sqpmethod": {"jac_fg": "nlp_jac_fg", "hess_lag": "nlp_hess_l"},
}
"""Solver option -> the function CasADi generates for it, per ``nlpsol`` plugin."""

log = logging.getLogger(__name__)


class CodegenWarning(UserWarning):
    """Compiled code falls back: a temporary cache directory, or CasADi's virtual machine."""


class CompileError(RuntimeError):
    """C code could not be generated, compiled or stored."""


def find_compiler() -> tuple[str, ...] | None:
    """The C compiler command, or None if there is none.

    ``$CC`` (split like a shell command, e.g. ``"ccache gcc"``) if it names a program on
    ``PATH``, else the first of ``cc``, ``gcc``, ``clang`` on ``PATH``. A library found in
    the cache is used without running the compiler, but a compiler must exist (its version
    is part of the key).

    Returns
    -------
    tuple of str or None
        The program's full path followed by the arguments of ``$CC``.
    """
    candidates = [["cc"], ["gcc"], ["clang"]]
    try:
        cc = shlex.split(os.environ.get("CC", ""))
    except ValueError:  # unbalanced quotes: not a command
        cc = []
    if cc:
        candidates.insert(0, cc)
    for command in candidates:
        path = shutil.which(command[0])
        if path:
            return (path, *command[1:])
    return None


def cache_directory(cache_dir: str | os.PathLike | None = None) -> Path:
    """The cache directory to use, created if needed.

    Parameters
    ----------
    cache_dir : path-like, optional
        Directory to use; default ``$CHS_OCP_CACHE``, else ``$XDG_CACHE_HOME/chs-ocp``, else
        ``~/.cache/chs-ocp``.

    Returns
    -------
    pathlib.Path
        That directory if files can be created in it; else (with a :class:`CodegenWarning`,
        once) a private temporary directory of this process, removed at exit.
    """
    wanted = Path(cache_dir) if cache_dir is not None else _default_directory()
    try:
        wanted.mkdir(parents=True, exist_ok=True, mode=0o700)
        handle, probe = tempfile.mkstemp(dir=wanted, prefix=".probe-")
        os.close(handle)
        os.unlink(probe)
    except OSError as exc:
        fallback = _temporary_directory()
        _warn_once(f"compiled-code cache {wanted} is not writable ({exc.strerror or exc}): "
                   f"using {fallback} for this run; set {CACHE_ENV} to a writable directory")
        return fallback
    return wanted


def compiled(f: ca.Function, *, derivatives: bool = True,
             cache_dir: str | os.PathLike | None = None,
             flags: Sequence[str] = DEFAULT_FLAGS) -> ca.Function:
    """``f`` as compiled C, from the cache or compiled now (module docstring).

    Parameters
    ----------
    f : casadi.Function
        A function CasADi can generate C for (SX, or MX of such nodes).
    derivatives : bool
        Also compile the forward derivative ``fwd1_<name>``: the result then has exact
        first derivatives (CasADi assembles Jacobians from forward directions); without it,
        and for second derivatives, asking for a derivative is an error.
    cache_dir : path-like, optional
        Cache directory (default: :func:`cache_directory`).
    flags : sequence of str
        Compiler flags besides ``-fPIC -shared``.

    Returns
    -------
    casadi.Function
        ``casadi.external`` of the library: the same name, inputs, outputs and sparsity as
        ``f``, and the same values to rounding. ``f`` itself if there is no C compiler (with a
        :class:`CodegenWarning`, once).

    Raises
    ------
    CompileError
        If the code cannot be generated, the compiler fails or the library cannot be stored.
    """
    externals = _externals([f], f.name(), cache_dir, flags, derivatives=derivatives)
    return f if externals is None else externals[0]


def compiled_nlpsol(name: str, plugin: str, nlp: dict, options: dict, *,
                    cache_dir: str | os.PathLike | None = None,
                    flags: Sequence[str] = DEFAULT_FLAGS) -> ca.Function:
    """``casadi.nlpsol(name, plugin, nlp, options)`` with compiled derivative functions.

    The solver is built once in CasADi's VM; the functions it generated for the gradient,
    the constraint Jacobian and the Hessian of the Lagrangian (``nlp_grad_f``, ``nlp_jac_g``,
    ``nlp_hess_l`` of ``ipopt``; ``nlp_jac_fg``, ``nlp_hess_l`` of ``sqpmethod``) are compiled
    into one cached library and given back to a second solver through its options
    (``grad_f``, ``jac_g``, ``jac_fg``, ``hess_lag``). The objective and constraint values
    (``nlp_f``, ``nlp_g``, ``nlp_fg``) stay in the VM: they are cheap and cannot be replaced
    through options.

    Parameters
    ----------
    name, plugin, nlp, options
        As for ``casadi.nlpsol`` (``nlp`` a dict of SX or MX expressions ``x``, ``p``, ``f``,
        ``g``).
    cache_dir, flags
        As for :func:`compiled`.

    Returns
    -------
    casadi.Function
        The solver; the VM solver if ``plugin`` is neither ``ipopt`` nor ``sqpmethod`` or
        there is no C compiler (with a :class:`CodegenWarning`, once).

    Raises
    ------
    CompileError
        As :func:`compiled`.
    """
    solver = ca.nlpsol(name, plugin, nlp, options)
    pieces = _NLPSOL_DERIVATIVES.get(plugin)
    if pieces is None:
        return solver
    functions = [solver.get_function(generated) for generated in pieces.values()]
    externals = _externals(functions, f"{name}_derivatives", cache_dir, flags)
    if externals is None:
        return solver
    return ca.nlpsol(name, plugin, nlp, {**options, **dict(zip(pieces, externals, strict=True))})


def _externals(functions: list[ca.Function], library: str,
               cache_dir: str | os.PathLike | None, flags: Sequence[str],
               derivatives: bool = False) -> list[ca.Function] | None:
    """``casadi.external`` of every function, from one library (None without a compiler).

    The key hashes the C code of ``functions`` and whether their forward derivatives are
    wanted: that code and the CasADi version (also in the key) determine the derivatives'
    code, which is generated only when the library is built.
    """
    compiler = find_compiler()
    if compiler is None:
        _warn_once("no C compiler ($CC, cc, gcc, clang) found: CasADi's virtual machine "
                   "evaluates the model (slower)")
        return None
    source = _source(functions, library)
    command = (*compiler, *flags, *_SHARED)
    key = hashlib.sha256("\0".join(
        (_FORMAT, ca.__version__, *command, *_LINK, _identity(compiler),
         "fwd1" if derivatives else "", source)).encode())
    entry = Path(key.hexdigest()) / f"{library}.so"
    names = [fn.name() for fn in functions]
    wanted = Path(cache_dir) if cache_dir is not None else _default_directory()
    loaded = _load(wanted / entry, names)  # a read-only cache still serves its entries
    if loaded is not None:
        return loaded
    path = cache_directory(cache_dir) / entry
    loaded = _load(path, names) if path != wanted / entry else None
    if loaded is not None:
        return loaded
    if derivatives:
        functions = functions + [fn.forward(1) for fn in functions]
        source = _source(functions, library)
    _build(source, command, path, sum(int(fn.n_instructions()) for fn in functions))
    return [ca.external(n, str(path)) for n in names]


def _load(path: Path, names: list[str]) -> list[ca.Function] | None:
    """The functions ``names`` of the library at ``path``; None if it is not there (or
    cannot be loaded, e.g. damaged on disk: it is then built anew)."""
    if not path.is_file():
        return None
    try:
        with interruptible():
            loaded = [ca.external(n, str(path)) for n in names]
    except RuntimeError:
        log.warning("cannot load %s: compiling it again", path)
        return None
    log.debug("loaded %s", path)
    return loaded


def _source(functions: list[ca.Function], library: str) -> str:
    """The C code of ``functions`` in one file."""
    try:
        generator = ca.CodeGenerator(f"{library}.c", {"with_header": False})
        for fn in functions:
            generator.add(fn)
        return generator.dump()
    except RuntimeError as exc:
        raise CompileError(f"no C code for {functions[0].name()}: "
                           f"{str(exc).strip().splitlines()[-1]}") from exc


def _build(source: str, command: tuple[str, ...], path: Path, operations: int) -> None:
    """Compile ``source`` with ``command`` into ``path`` (temporary file, atomic rename)."""
    log.info("compiling %s (%d operations): about %.0f s, once (cached in %s)",
             path.stem, operations, _expected_seconds(operations), path.parent.parent)
    start = time.perf_counter()
    try:
        path.parent.mkdir(exist_ok=True, mode=0o700)
        with tempfile.TemporaryDirectory(dir=path.parent, prefix=".build-") as scratch:
            c_file = Path(scratch) / f"{path.stem}.c"
            c_file.write_text(source)
            built = Path(scratch) / path.name
            args = [*command, str(c_file), "-o", str(built), *_LINK]
            proc = subprocess.run(args, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                detail = (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1]
                raise CompileError(f"{shlex.join(args[:len(command)])} failed on "
                                   f"{path.stem}: {detail}")
            os.replace(built, path)
    except OSError as exc:
        raise CompileError(f"cannot build {path}: {exc.strerror or exc}") from exc
    log.info("compiled %s in %.1f s", path.stem, time.perf_counter() - start)


def _expected_seconds(operations: int) -> float:
    """Rough compile time [s] at -O1 of gcc 12 on the 2-core machine of the benchmarks:
    1.8 s for the 3-MBC dynamics (13.7k operations), 6-10 s with its forward derivative
    (54k), 13 s for the derivatives of the centralized NMPC program (124k)."""
    return 0.2 + 1.3e-4 * operations


@functools.cache
def _identity(compiler: tuple[str, ...]) -> str:
    """The compiler's version line and target (empty where it cannot tell)."""
    lines = []
    for option in ("--version", "-dumpmachine"):
        try:
            out = subprocess.run([*compiler, option], capture_output=True, text=True,
                                 timeout=60, check=False).stdout
        except (OSError, subprocess.SubprocessError):
            out = ""
        lines.append(out.strip().splitlines()[0] if out.strip() else "")
    return "\n".join(lines)


def _default_directory() -> Path:
    """``$CHS_OCP_CACHE``, else ``$XDG_CACHE_HOME/chs-ocp``, else ``~/.cache/chs-ocp``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "chs-ocp"


@functools.cache
def _temporary_directory() -> Path:
    """A private cache directory of this process (removed at exit)."""
    path = tempfile.mkdtemp(prefix="chs-ocp-cache-")
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return Path(path)


@functools.cache
def _warn_once(message: str) -> None:
    """Warn with :class:`CodegenWarning` the first time a message comes up in this process."""
    warnings.warn(message, CodegenWarning, stacklevel=5)
