"""Floor estimation (issue 16 item 4, offline): recovery of a known floor from simulated logs
with realistic noise, the reported uncertainty against the errors over repeated seeds, and
the fit a user would write instead, side by side in one run.

The log: one MBC starting and making two turns over 12 s, sampled at 0.1 s, on a floor
(``mu_y`` 0.62, ``phi`` 26 deg, ``K`` 0.03 m) other than the model file's (0.5, 30, 0.025);
noise 1 cm on the positions and 0.2 deg on the headings, one seed per case. Rows:

- ``chs-ocp estimate`` (:func:`chs_ocp.estimate.fit.estimate`): multiple shooting with RK4
  (the default for one MBC) and Radau collocation of the free-body DAE (the default for a
  train), Gauss-Newton IPOPT, covariance from its KKT matrix;
- the peer: ``scipy.optimize.least_squares`` on the same residuals as functions of the keys
  alone, each evaluation a simulation of the log's commands by ``chs.simulate`` (CVODES) from
  the true initial state (a peer that is told where the train starts), the Jacobian by
  finite differences, the covariance ``(J^T J)^-1``.

Per row: cases, converged, the 95 % interval's coverage per key, the RMS of the errors in
reported standard errors, median wall time per fit.

    python benchmarks/bench_estimate.py            # estimate.{json,md,meta.json}
    python benchmarks/bench_estimate.py --quick    # 4 seeds
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import common
import numpy as np
from scipy.optimize import least_squares

from chs_ocp.estimate.fit import Z95, estimate
from chs_ocp.estimate.log import RunLog, log_from_result
from chs_ocp.estimate.options import EstimationOptions, key_range
from chs_ocp.physics.model import load_model
from chs_ocp.sim.integrators import SimOptions
from chs_ocp.sim.simulate import simulate

MODEL = common.REPO_ROOT / "models" / "mbc_coal_dust.toml"
TRUE = {"terrain.mu_y": 0.62, "terrain.friction_angle_deg": 26.0,
        "terrain.shear_modulus": 0.03}
SIGMA_POSITION, SIGMA_HEADING_DEG = 0.01, 0.2
COLUMNS = (
    common.Column("method", "method"),
    common.Column("cases", "cases", "d"),
    common.Column("converged", "converged", "d"),
    common.Column("coverage_mu_y", "95 % coverage mu_y", ".2f"),
    common.Column("coverage_phi", "95 % coverage phi", ".2f"),
    common.Column("coverage_K", "95 % coverage K", ".2f"),
    common.Column("z_rms", "RMS error / std", ".2f"),
    common.Column("median_s", "median fit [s]", ".2f"),
)


def _log() -> tuple[RunLog, np.ndarray]:
    """The noise-free log and its true initial state."""
    plant = load_model(MODEL, TRUE)
    t = np.arange(120) * 0.1
    u = np.full((t.size, 2), 0.6)
    u[(t >= 3) & (t < 8)] = [0.8, 0.35]
    u[t >= 8] = [0.35, 0.75]
    x0 = plant.initial_state()
    result = simulate(plant, x0, u, 12.0, dt=0.1, options=SimOptions(reltol=1e-12,
                                                                     abstol=1e-12))
    return log_from_result(result), x0


def _noisy(log: RunLog, seed: int) -> RunLog:
    rng = np.random.default_rng(seed)
    poses = log.poses.copy()
    poses[:, 0:2] += SIGMA_POSITION * rng.standard_normal((log.t.size, 2))
    poses[:, 2] += np.radians(SIGMA_HEADING_DEG) * rng.standard_normal(log.t.size)
    return RunLog(log.t, log.u, poses, source=f"seed {seed}")


def _ours(log: RunLog, integrator: str) -> tuple[bool, np.ndarray, np.ndarray]:
    options = EstimationOptions(keys=tuple(TRUE), sigma_position=SIGMA_POSITION,
                                sigma_heading_deg=SIGMA_HEADING_DEG, stride=2,
                                integrator=integrator)
    est = estimate(load_model(MODEL), log, options)
    return est.success, est.values, est.std


def _peer(log: RunLog, x0: np.ndarray) -> tuple[bool, np.ndarray, np.ndarray]:
    """Single shooting over the keys with scipy's trust-region least squares (bounded to the
    keys' plausible ranges)."""
    keys = tuple(TRUE)
    start = np.array([getattr(load_model(MODEL).params.terrain, k.removeprefix("terrain."))
                      for k in keys])
    weights = np.array([SIGMA_POSITION, SIGMA_POSITION, np.radians(SIGMA_HEADING_DEG)])

    def residuals(q: np.ndarray) -> np.ndarray:
        model = load_model(MODEL, {k: float(v) for k, v in zip(keys, q * start, strict=True)})
        result = simulate(model, model.extend(x0[:6], np.zeros(2)), log.u, log.duration,
                          dt=0.1)
        if result.t.size != log.t.size:
            return np.full(3 * log.t.size, 1e3)
        return ((result.x[:, :3] - log.poses) / weights).ravel()

    # within the keys' plausible ranges, as the project's fit (a model file outside them
    # does not load)
    bounds = np.array([key_range(k) for k in keys]).T / start
    fit = least_squares(residuals, np.ones(len(keys)), x_scale=np.ones(len(keys)),
                        bounds=(bounds[0], bounds[1]), diff_step=1e-6, xtol=1e-10,
                        ftol=1e-10, max_nfev=200)
    cov = np.linalg.pinv(fit.jac.T @ fit.jac)
    return bool(fit.success), fit.x * start, np.sqrt(np.diag(cov)) * start


def _row(method: str, fits: list[tuple[bool, np.ndarray, np.ndarray]],
         times: list[float]) -> dict[str, Any]:
    truth = np.array(list(TRUE.values()))
    ok = [f for f in fits if f[0]]
    z = np.array([(values - truth) / std for _, values, std in ok]) if ok else np.zeros((0, 3))
    inside = (np.abs(z) <= Z95).mean(axis=0) if ok else np.full(3, np.nan)
    return {"method": method, "cases": len(fits), "converged": len(ok),
            "coverage_mu_y": float(inside[0]), "coverage_phi": float(inside[1]),
            "coverage_K": float(inside[2]),
            "z_rms": float(np.sqrt(np.mean(z**2))) if ok else float("nan"),
            "median_s": statistics.median(times)}


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark and write ``estimate.json``, ``estimate.md`` and
    ``estimate.meta.json``."""
    parser = common.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=40)
    args = parser.parse_args(argv)
    seeds = range(4 if args.quick else args.seeds)
    log, x0 = _log()
    methods = {"chs-ocp estimate (multiple shooting, RK4, GN)": lambda n: _ours(n, "rk4"),
               "chs-ocp estimate (Radau collocation, GN)": lambda n: _ours(n, "collocation"),
               "scipy least_squares (single shooting, FD)": lambda noisy: _peer(noisy, x0)}
    results: dict[str, tuple[list, list]] = {name: ([], []) for name in methods}
    for seed in seeds:  # interleaved: both methods on every seed in turn
        noisy = _noisy(log, seed)
        for name, fit in methods.items():
            tic = time.perf_counter()
            results[name][0].append(fit(noisy))
            results[name][1].append(time.perf_counter() - tic)
        print(f"seed {seed}: " + "; ".join(f"{name.split(' (')[0]} {fits[-1][1].round(4)}"
                                          for name, (fits, _) in results.items()), flush=True)
    rows = [_row(name, fits, times) for name, (fits, times) in results.items()]
    notes = [
        f"{len(seeds)} seeds of a 12 s log of one MBC (start, two turns) at 0.1 s, noise "
        f"{SIGMA_POSITION} m and {SIGMA_HEADING_DEG} deg; true floor "
        + ", ".join(f"{k} = {v}" for k, v in TRUE.items())
        + "; the model file's floor as start. Coverage: share of the seeds whose 95 % interval "
        "holds the true value (0.95 expected). RMS error / std: 1 if the reported standard "
        "errors are right.",
        "The peer is told the true initial state; chs-ocp estimate estimates it.",
    ]
    common.write_results(args.out, "estimate", rows, COLUMNS, "Floor estimation from logs",
                         {"quick": args.quick, "seeds": len(seeds)}, notes)
    return rows


if __name__ == "__main__":
    main()
