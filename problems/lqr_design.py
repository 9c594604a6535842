"""LQR vs PID path following of the 3-MBC train (and one MBC), straight and in a 25 m turn.

Trims the model, linearizes it in path coordinates, designs a sampled LQR (dlqr on the ZOH
model at the control period) and a per-MBC PI(D) heading-and-offset controller, and runs both
on the nonlinear simulator from 0.3 m lateral offset and 3 deg heading error with the
track speeds saturated. Writes ``results/lqr_design/``: ``comparison.md``, ``comparison.json``,
Bode and step plots of the key transfer functions and the closed-loop lateral offsets.

    python problems/lqr_design.py [--out DIR] [--t-final 40]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import chs_ocp as chs
from chs_ocp.lincontrol import (
    PIDController,
    closed_loop,
    design_lqr,
    design_pid,
)
from chs_ocp.linearize import path_error_model, plot_key_transfers
from chs_ocp.results import atomic_write_bytes, atomic_write_json
from chs_ocp.trim import trim

ROOT = Path(__file__).resolve().parents[1]
SPEED = 0.5
MAX_TRACK_SPEED = 1.5
CASES = [("mbc_coal_dust", math.inf), ("mbc_coal_dust", 25.0),
         ("chs_3mbc", math.inf), ("chs_3mbc", 25.0)]


def fmt(values) -> str:
    """A list of numbers (or None) as a compact string."""
    return " / ".join("-" if v is None else f"{v:.3g}" for v in values)


def main(argv: list[str] | None = None) -> list[dict]:
    """Run every case and write the report; return its rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "lqr_design")
    parser.add_argument("--t-final", type=float, default=40.0)
    args = parser.parse_args(argv)
    rows = []
    for name, radius in CASES:
        model = chs.load_model(ROOT / "models" / f"{name}.toml")
        tr = trim(model, SPEED, radius)
        tag = f"{name}_{'straight' if math.isinf(radius) else f'R{radius:g}'}"
        plot_key_transfers(path_error_model(model, tr, name=tag), args.out, tag)
        lqr, _ = design_lqr(model, tr, dt=0.05, max_track_speed=MAX_TRACK_SPEED)
        pid = PIDController(model, tr, design_pid(model, tr), MAX_TRACK_SPEED)
        fig, ax = plt.subplots(figsize=(8, 4))
        for label, controller in (("LQR", lqr), ("PID", pid)):
            res = closed_loop(model, tr, controller, args.t_final)
            rows.append({"case": tag, "controller": label, "message": res.message,
                         **res.metrics})
            for i in range(model.n_mbc):
                ax.plot(res.t, res.outputs[f"ey_{i + 1}"],
                        "-" if label == "LQR" else "--", label=f"{label} MBC {i + 1}")
        ax.set(xlabel="t [s]", ylabel="lateral offset e_y [m]", title=tag)
        ax.grid(True, alpha=0.3)
        ax.legend(ncol=2, fontsize=8)
        fig.savefig(args.out / f"{tag}_closed_loop.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
    lines = ["| case | controller | success | max e_y [m] | rms e_y [m] | settling (3 cm) [s] "
             "| max e_psi [deg] | max track speed [m/s] |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['case']} | {r['controller']} | {r['success']} | "
              f"{fmt(r['max_lateral_offset_m'])} | {fmt(r['rms_lateral_offset_m'])} | "
              f"{fmt(r['settling_time_s'])} | {fmt(r['max_heading_error_deg'])} | "
              f"{r['max_track_speed_m_s']:.3g} |" for r in rows]
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(args.out / "comparison.md", ("\n".join(lines) + "\n").encode())
    atomic_write_json(args.out / "comparison.json", rows)
    print("\n".join(lines))
    return rows


if __name__ == "__main__":
    main()
