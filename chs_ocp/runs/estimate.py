"""``chs-ocp estimate LOG``: fit floor keys of a model file to a logged run, and write what
was found.

Output directory (default ``results/estimate_<log name>/``):

- ``estimate.json``: the estimate, standard errors and 95 % intervals, correlations, which
  keys the log identifies (and which combinations it does not separate), the fit's
  residuals against the declared noise, the software versions;
- ``model.toml``: the model file with the estimated values (a model file like any other);
- ``residuals.png``: measured minus fitted per channel, with the declared noise band;
- ``replay.png``: the log's commands replayed open loop from the fitted initial state, on
  the file's floor and on the estimated one, against the logged positions.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tomllib
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from chs_ocp.config.declare import ParameterError
from chs_ocp.config.errors import InputFileError
from chs_ocp.estimate.fit import Estimate, estimate
from chs_ocp.estimate.log import LogError, RunLog, load_log
from chs_ocp.estimate.options import EstimationOptions
from chs_ocp.physics.model import Model, load_model
from chs_ocp.physics.terrain import FLOOR_KEYS
from chs_ocp.runs.saved import saved_options
from chs_ocp.sim.results import SUMMARY_FILE, Result, atomic_write_bytes, software_versions
from chs_ocp.sim.simulate import simulate
from chs_ocp.viz.estimate import replay_figure, residuals_figure
from chs_ocp.viz.figure import save_png

__all__ = ["ESTIMATE_FILE", "MODEL_FILE", "REPLAY_FIGURE", "RESIDUALS_FIGURE", "add_arguments",
           "estimate_command", "estimate_table", "log_window", "run_estimate",
           "write_model_file"]

ESTIMATE_FILE = "estimate.json"
MODEL_FILE = "model.toml"
RESIDUALS_FIGURE = "residuals.png"
REPLAY_FIGURE = "replay.png"


def log_window(log: RunLog, text: str | None) -> RunLog:
    """The part ``START:STOP`` [s] of the log (either side may be empty: the log's end).

    Raises
    ------
    LogError
        Not two numbers, an empty window, or a window that reaches outside the log (naming
        ``--window`` and the log's time span).
    """
    if text is None:
        return log
    start_text, sep, stop_text = text.partition(":")
    try:
        start = float(start_text) if start_text.strip() else float(log.t[0])
        stop = float(stop_text) if stop_text.strip() else float(log.t[-1])
    except ValueError:
        start = stop = float("nan")
    span = f"the log runs from t = {log.t[0]:.6g} s to {log.t[-1]:.6g} s"
    if not sep or not (np.isfinite(start) and np.isfinite(stop)):
        raise LogError(log.source, "", f"--window {text!r}: expected START:STOP in seconds")
    if start < log.t[0] - 1e-9 or stop > log.t[-1] + 1e-9:
        raise LogError(log.source, "", f"--window {text!r} reaches outside the log: {span}")
    if np.count_nonzero((log.t >= start) & (log.t <= stop)) < 3:
        raise LogError(log.source, "", f"--window {text!r} holds fewer than 3 samples ({span})")
    return log.window(start, stop)


def write_model_file(source: str | os.PathLike, values: dict[str, float], path: Path,
                     comment: str) -> Path:
    """A copy of the model file ``source`` with its ``[terrain]`` replaced by the estimated
    floor (every floor key written out, so that a terrain preset is no longer referenced),
    checked by loading it."""
    source = Path(source)
    with open(source, "rb") as file:
        data = tomllib.load(file)
    terrain = load_model(source).params.terrain
    table = {key: float(getattr(terrain, key)) for key in FLOOR_KEYS}
    table.update({k.removeprefix("terrain."): float(v) for k, v in values.items()})
    data["terrain"] = table
    header = "".join(f"# {line}\n" for line in comment.splitlines())
    atomic_write_bytes(path, (header + tomli_w.dumps(data)).encode())
    load_model(path)  # a model file like any other
    return path


def _replay(model: Model, log: RunLog, x0: np.ndarray) -> Result:
    """The log's commands (zero-order hold) from ``x0`` on ``model`` (the simulation's clock
    starts at 0, the log's at ``t[0]``)."""
    steps = np.diff(log.t)

    def command(t: float, x: np.ndarray) -> np.ndarray:
        k = int(np.searchsorted(log.t, log.t[0] + t + 1e-9 * steps.min(), side="right")) - 1
        return log.u[min(max(k, 0), log.u.shape[0] - 1)]

    result = simulate(model, x0, command, log.duration, dt=float(np.min(steps)))
    result.t = result.t + log.t[0]
    return result


def _position_error(result: Result, log: RunLog) -> float:
    """Largest distance [m] between a replayed and a logged MBC position."""
    worst = 0.0
    for j in range(log.n_mbc):
        xs = np.interp(result.t, log.t, log.poses[:, 3 * j])
        ys = np.interp(result.t, log.t, log.poses[:, 3 * j + 1])
        worst = max(worst, float(np.max(np.hypot(result.x[:, 6 * j] - xs,
                                                 result.x[:, 6 * j + 1] - ys))))
    return worst


def _summary(est: Estimate, model_file: str, errors: dict[str, float]) -> dict[str, Any]:
    ident = est.identifiability
    keys = {}
    for k, key in enumerate(est.keys):
        low, high = est.interval(k)
        keys[key] = {"value": float(est.values[k]), "file_value": float(est.file_values[k]),
                     "std": _number(est.std[k]), "ci95": [_number(low), _number(high)],
                     "verdict": ident.verdicts[k],
                     "log_only_std_in_prior_std": _number(ident.data_std[k]),
                     "prior_std": float(est.problem.theta_scales[k]),
                     "at_bound": est.at_bound[k]}
    fit = est.fit
    return {
        "format": "chs-ocp estimate", "format_version": 1,
        "log": est.log.source, "model_file": model_file,
        "window_s": [float(est.log.t[0]), float(est.log.t[-1])],
        "success": fit.success,
        "keys": keys,
        "correlation": [[_number(c) for c in row] for row in est.correlation],
        "statements": list(ident.statements),
        "fit": {"status": fit.status, "iterations": fit.iterations,
                "wall_time_s": fit.wall_time_s, "cost": fit.cost,
                "noise_ratio": est.noise_ratio, "residual_rms": est.residual_rms,
                "hessian": fit.hessian, "nodes": int(est.problem.nodes.size),
                "rk4_steps_per_sample": (est.problem.substeps if est.problem.method == "rk4"
                                         else None),
                "integrator": est.problem.method, "variables": int(est.fit.w.size)},
        "replay_max_position_error_m": errors,
        "options": {name: (list(v) if isinstance(v, tuple) else v)
                    for name, v in est.options.__dict__.items()},
        "software": software_versions(),
    }


def _number(value: float) -> float | None:
    """JSON has no inf or NaN: None."""
    value = float(value)
    return value if np.isfinite(value) else None


def run_estimate(log_path: str | os.PathLike, out: str | os.PathLike,
                 options: EstimationOptions, model_path: str | os.PathLike | None = None,
                 window: str | None = None,
                 note: Callable[[str], None] | None = None) -> Estimate:
    """Load the log and the model, fit, write the outputs (module docstring).

    Parameters
    ----------
    log_path : path
        Result directory or CSV file (:func:`chs_ocp.estimate.log.load_log`).
    out : path
        Output directory (created).
    options : EstimationOptions
    model_path : path, optional
        Model file; default: the model file of the run that wrote the result directory.
    window : str, optional
        ``START:STOP`` [s], the part of the log to fit.
    note : callable, optional
        Receives status lines.

    Raises
    ------
    InputFileError
        Bad log, model file or window (one line naming the file and the column or key).
    """
    note = note or (lambda text: None)
    log = log_window(load_log(log_path), window)
    model_path, model = _model_for(Path(log_path), model_path)
    if log.n_mbc != model.n_mbc:
        raise LogError(log.source, f"X_{min(log.n_mbc, model.n_mbc) + 1}",
                       f"the log has {log.n_mbc} MBCs, the model file {model_path} "
                       f"{model.n_mbc}")
    note(f"fitting {', '.join(options.keys)} to {log.t.size} samples "
         f"({log.duration:.1f} s) of {log.source}")
    est = estimate(model, log, options)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    note(f"{est.fit.status} after {est.fit.iterations} iterations, {est.fit.wall_time_s:.1f} s;"
         " replaying the log on both floors")
    fitted = Model(params=load_model(model_path, est.overrides()).params,
                   options=model.options)
    x0, fitted_log = est.fit.x[0], est.log  # (without a standstill at the start)
    replays = (_replay(model, fitted_log, x0), _replay(fitted, fitted_log, x0))
    errors = {"file_floor": _position_error(replays[0], fitted_log),
              "estimated_floor": _position_error(replays[1], fitted_log)}
    summary = _summary(est, str(model_path), errors)
    atomic_write_bytes(out / ESTIMATE_FILE,
                       json.dumps(summary, indent=1, allow_nan=False).encode())
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"Estimated by chs-ocp estimate from {log.source} ({stamp}), from {model_path}:"]
    lines += [f"  {key} = {v:.6g} +- {s:.2g} ({verdict})" for key, v, s, verdict in
              zip(est.keys, est.values, est.std, est.identifiability.verdicts, strict=True)]
    write_model_file(model_path, est.overrides(), out / MODEL_FILE, "\n".join(lines))
    save_png(residuals_figure(est), out / RESIDUALS_FIGURE)
    save_png(replay_figure(est, *replays, (errors["file_floor"], errors["estimated_floor"])),
             out / REPLAY_FIGURE)
    return est


def _model_for(log_path: Path, model_path: str | os.PathLike | None) -> tuple[str, Model]:
    """The model to fit: the model file (``--model``, default the one the logged run
    recorded) with the options of the logged run (a tail's rail pose, the traction
    integral); the run's model overrides are not applied: the floor keys start from the
    file's values, and the others are the file's."""
    directory = log_path.parent if log_path.name == "result.npz" else log_path
    metadata: dict[str, Any] = {}
    if directory.is_dir():
        try:
            metadata = json.loads((directory / SUMMARY_FILE).read_text()).get("metadata", {})
        except (OSError, ValueError) as exc:
            raise InputFileError(str(directory), "", f"{SUMMARY_FILE} cannot be read "
                                                     f"({exc})") from None
    if model_path is None:
        model_path = metadata.get("model_file")
        if not model_path:
            raise InputFileError(str(log_path), "", "give --model: the log does not record "
                                                    "its model file")
        if not Path(model_path).is_file():
            raise InputFileError(str(log_path), "", f"give --model: the log's model file "
                                                    f"{model_path} is not found from here")
    model = load_model(model_path)
    if metadata:
        model = Model(params=model.params, options=saved_options(metadata, directory))
    elif model.params.tail:
        raise InputFileError(str(log_path), "", f"the model file {model_path} has a tailpiece "
                                                "(tail = true), whose rail pose a CSV log does "
                                                "not give: fit a result directory")
    return str(model_path), model


_OPTIONS = {"keys": "--keys", "sigma_position": "--sigma-position",
            "sigma_heading_deg": "--sigma-heading", "sigma_pig_angle_deg": "--sigma-pig-angle",
            "sigma_dolly": "--sigma-dolly", "stride": "--stride",
            "collocation_degree": "--collocation-degree"}
"""The command-line option of each field of :class:`EstimationOptions` it sets."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``chs-ocp estimate``."""
    defaults = EstimationOptions()
    parser.add_argument("log", help="result directory of a run, or a CSV log (columns: "
                                    "chs_ocp.estimate.log)")
    parser.add_argument("--model", metavar="FILE", help="model file (default: the one the "
                                                        "logged run used)")
    parser.add_argument("--keys", default=",".join(defaults.keys),
                        help="floor keys to estimate, comma-separated (default: %(default)s)")
    parser.add_argument("--out", metavar="DIR", help="output directory (default: "
                                                     "results/estimate_<log name>/)")
    parser.add_argument("--window", metavar="START:STOP", help="fit only this part of the log "
                                                              "[s]")
    parser.add_argument("--sigma-position", type=float, default=defaults.sigma_position,
                        metavar="M", help="noise of the positions [m] (default: %(default)s)")
    parser.add_argument("--sigma-heading", type=float, default=defaults.sigma_heading_deg,
                        metavar="DEG", help="noise of the headings [deg] (default: "
                                            "%(default)s)")
    parser.add_argument("--sigma-pig-angle", type=float, default=defaults.sigma_pig_angle_deg,
                        metavar="DEG", help="noise of the pig angles [deg] (default: "
                                            "%(default)s)")
    parser.add_argument("--sigma-dolly", type=float, default=defaults.sigma_dolly, metavar="M",
                        help="noise of the dolly positions [m] (default: %(default)s)")
    parser.add_argument("--stride", type=int, default=defaults.stride, metavar="N",
                        help="log samples per shooting interval; only the samples at the "
                             "nodes are fitted (default: %(default)s)")
    parser.add_argument("--integrator", choices=("auto", "rk4", "cvodes", "collocation"),
                        default=defaults.integrator,
                        help="the model between samples: RK4 or CVODES shooting, or Radau "
                             "collocation of the chain's free-body DAE; auto: rk4 for one "
                             "MBC, collocation for a train (default: %(default)s)")
    parser.add_argument("--collocation-degree", type=int, default=defaults.collocation_degree,
                        metavar="D", help="Radau points per sample with --integrator "
                                          "collocation (default: %(default)s)")
    parser.add_argument("--no-prior", action="store_true",
                        help="no weak prior on the keys (a key the log does not determine "
                             "then makes the problem singular)")
    parser.add_argument("--quiet", action="store_true", help="no status lines")


def estimate_command(args: argparse.Namespace, note: Callable[[str], None]) -> int:
    """``chs-ocp estimate``: the exit code (0 converged, 1 the solve did not converge)."""
    try:
        options = EstimationOptions(keys=args.keys, sigma_position=args.sigma_position,
                                    sigma_heading_deg=args.sigma_heading,
                                    sigma_pig_angle_deg=args.sigma_pig_angle,
                                    sigma_dolly=args.sigma_dolly, stride=args.stride,
                                    integrator=args.integrator,
                                    collocation_degree=args.collocation_degree,
                                    prior=not args.no_prior)
    except ParameterError as exc:
        option = _OPTIONS.get(exc.fields[0] if exc.fields else "", "")
        detail = str(exc).partition(": ")[2] or str(exc)
        raise InputFileError(f"chs-ocp estimate {option}".strip(), "", detail) from None
    out = Path(args.out) if args.out else Path("results") / f"estimate_{Path(args.log).stem}"
    est = run_estimate(args.log, out, options, args.model, args.window, note)
    print(estimate_table(est, out))
    if not est.success:
        print(f"chs-ocp: the estimation did not converge: {est.fit.status}", file=sys.stderr)
        return 1
    return 0


def estimate_table(est: Estimate, out: Path) -> str:
    """The estimate as a text table, the statements and the files written."""
    rows = [f"{'key':28s} {'value':>11s} {'file':>11s} {'std':>10s}  95 % interval"
            "            verdict"]
    for k, key in enumerate(est.keys):
        low, high = est.interval(k)
        rows.append(f"{key:28s} {est.values[k]:11.5g} {est.file_values[k]:11.5g} "
                    f"{est.std[k]:10.3g}  [{low:.5g}, {high:.5g}]  "
                    f"{est.identifiability.verdicts[k]}"
                    + ("  (at its bound)" if est.at_bound[k] else ""))
    rows += [f"- {text}" for text in est.identifiability.statements]
    rows.append(f"residuals / declared noise: {est.noise_ratio:.3g}; {est.fit.status}, "
                f"{est.fit.iterations} iterations, {est.fit.wall_time_s:.1f} s")
    rows.append(f"written: {out / ESTIMATE_FILE}, {out / MODEL_FILE}, "
                f"{out / RESIDUALS_FIGURE}, {out / REPLAY_FIGURE}")
    return "\n".join(rows)
