"""LQR vs PID path following of one MBC and the 3-MBC train: trim cases and a crosscut turn.

Trims the model (the relaxed formulation of the model files), linearizes it in path
coordinates, designs two sampled LQRs (dlqr on the ZOH model at the control period): on the
nominal linearization (the default for a relaxed model: track slips, lateral filters and dolly
bristles in the feedback, the dolly friction weighted against its capacity) and on the
free-dolly model (the seed formulation's design, which regulates the dolly positions and
neglects the contact compliances); and a per-MBC PI(D) heading-and-offset controller. It runs
them on the nonlinear simulator with the track speeds saturated:

- straight and 25 m-turn trims of one MBC and of the train, from 0.3 m lateral offset and
  3 deg heading error (40 s);
- the train along entry 1 turning left into crosscut 2 of a room-and-pillar panel at 0.5 m/s,
  placed on the path with MBC 1 20 m along it and 0.3 m left of it, until MBC 3 is 40 m past
  the turn (gains of the straight trim, curvature feed-forward; the LQRs' reference is the
  steady motion at each MBC's path curvature, between the straight trim and the trim at the
  turn's radius). The default panel (6 m
  openings, 90 deg) has no centreline path the train fits through (the 12.2 m pigs cut the
  inner pillar corner), so two wider panels are used: 90 deg with 10 m openings and a 8 m
  turn, and 60 deg crosscuts with 8 m openings and a 12 m turn (the best clearance of a train
  laid exactly on these paths is 0.38 m and 0.50 m, both by the pigs).

Writes ``results/lqr_design/``: ``comparison.md``, ``comparison.json``, Bode and step plots of
the key transfer functions, the closed-loop lateral offsets and, for the mine cases, top views
of the train among the pillars (``<case>_<lqr|lqr_free|pid>_topview.png``). The table's
"max dolly slide" is the largest travel of a dolly on its MBC during the run.

    python problems/lqr_design.py [--out DIR] [--t-final 40] [--quick]

``--t-final T``: duration of the trim cases [s] (default 40; 10 with ``--quick``).
``--quick``: the same pipeline on three cases, about 40 s of CPU instead of 9 minutes: the
straight trim of one MBC, the 25 m-turn trim of the train (where the seed formulation's
locked-dolly design drives a dolly into its limit) and the 90 deg crosscut for its first 10 s
only (the train still on the entry, the 0.3 m offset being removed).
"""

from __future__ import annotations

import argparse
import math
from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Polygon

import chs_ocp as chs
from chs_ocp.control.lincontrol import PIDController, closed_loop, design_lqr, design_pid
from chs_ocp.control.linearize import path_error_model, plot_key_transfers
from chs_ocp.control.pathfollow import follow_path
from chs_ocp.control.trim import trim
from chs_ocp.mine.layout import MineLayout, path_entry_to_crosscut
from chs_ocp.sim.results import atomic_write_bytes, atomic_write_json
from chs_ocp.viz.topview import path_figure, save_png

ROOT = Path(__file__).resolve().parents[1]
SPEED = 0.5
MAX_TRACK_SPEED = 1.5
DT = 0.05
TRIM_CASES = [("mbc_coal_dust", math.inf), ("mbc_coal_dust", 25.0),
              ("chs_3mbc", math.inf), ("chs_3mbc", 25.0)]
MINE_CASES = [(90.0, 10.0, 8.0), (60.0, 8.0, 12.0)]  # crosscut angle [deg], width, radius [m]
S_HEAD, EXIT, PAST_TURN, OFFSET = 20.0, 45.0, 40.0, 0.3
# --quick: one MBC straight, the train in the 25 m turn, the 90 deg crosscut for 10 s
QUICK_TRIM_CASES = [TRIM_CASES[0], TRIM_CASES[3]]
QUICK_MINE_CASES = MINE_CASES[:1]
QUICK_MINE_DURATION, QUICK_T_FINAL = 10.0, 10.0


def fmt(values) -> str:
    """A number, a list of numbers (or None) as a compact string."""
    if values is None or isinstance(values, float | int):
        values = [values]
    return " / ".join("-" if v is None else f"{v:.3g}" for v in values)


def controllers(model, tr, reference=None) -> list:
    """The compared controllers ``(file key, label, controller)`` on a reference (default the
    trim's line or circle)."""
    lqr = partial(design_lqr, model, tr, dt=DT, max_track_speed=MAX_TRACK_SPEED,
                  reference=reference)
    return [
        ("lqr", "LQR (nominal design)", lqr(free_dollies=False)[0]),
        ("lqr_free", "LQR (free-dolly design)", lqr(free_dollies=True)[0]),
        ("pid", "PID", PIDController(model, tr, MAX_TRACK_SPEED, reference,
                                     gains=design_pid(model, tr))),
    ]


def dolly_slide(res, model) -> float | None:
    """Largest travel of a dolly on its MBC during a run [m] (None for one MBC)."""
    slides = [float(np.ptp(res.outputs[f"e_D_{k}"])) for k in range(2, model.n_mbc + 1)]
    return max(slides) if slides else None


def mine_background(layout: MineLayout, path):
    """Top-view background: the pillars and barriers, and the path's centreline dashed."""
    def draw(ax) -> None:
        for vertices in layout.obstacles():
            ax.add_patch(Polygon(vertices, closed=True, facecolor="0.8", edgecolor="0.5",
                                 zorder=1))
        x, y, _, _ = path.point(path.grid[(path.grid >= 0) & (path.grid <= path.length)])
        ax.plot(x, y, color="0.35", linestyle=(0, (6, 4)), linewidth=0.8, zorder=1.5)
    return draw


def cases(t_final: float, quick: bool = False) -> list[dict]:
    """Every case (``quick``: the three of ``--quick``): tag, model, trim, reference, how to
    run a controller, background."""
    out = []
    for name, radius in QUICK_TRIM_CASES if quick else TRIM_CASES:
        model = chs.load_model(ROOT / "models" / f"{name}.toml")
        tr = trim(model, SPEED, radius)
        tag = f"{name}_{'straight' if math.isinf(radius) else f'R{radius:g}'}"
        out.append({"tag": tag, "model": model, "trim": tr, "reference": None,
                    "run": partial(closed_loop, model, tr, t_final=t_final, dt=DT),
                    "background": None, "description": f"{name}, trim R = {radius:g} m"})
    model = chs.load_model(ROOT / "models" / "chs_3mbc.toml")
    tr = trim(model, SPEED)
    for angle, width, radius in QUICK_MINE_CASES if quick else MINE_CASES:
        layout = MineLayout(entry_width=width, crosscut_width=width, crosscut_angle_deg=angle)
        path = path_entry_to_crosscut(layout, 1, 2, "left", exit=EXIT, radius=radius,
                                      transition_length=4.0)
        duration = (QUICK_MINE_DURATION if quick
                    else (path.length - EXIT + PAST_TURN - S_HEAD) / SPEED)
        out.append({
            "tag": f"chs_3mbc_crosscut{angle:g}_W{width:g}_R{radius:g}", "model": model,
            "trim": tr, "reference": path,
            "run": partial(follow_path, model, path, t_final=duration, s_head=S_HEAD,
                           speed=SPEED, offset=OFFSET, layout=layout, dt=DT),
            "background": mine_background(layout, path),
            "description": (f"chs_3mbc, entry 1 -> crosscut 2, {angle:g} deg, {width:g} m "
                            f"openings, R = {radius:g} m, {duration:.0f} s"),
        })
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    """Run every case and write the report; return its rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "lqr_design")
    parser.add_argument("--t-final", type=float, default=None,
                        help="duration of the trim cases [s] (default 40; 10 with --quick)")
    parser.add_argument("--quick", action="store_true",
                        help="three cases, the crosscut for 10 s (about 40 s of CPU)")
    args = parser.parse_args(argv)
    if args.t_final is None:
        args.t_final = QUICK_T_FINAL if args.quick else 40.0
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for case in cases(args.t_final, args.quick):
        tag, model, tr = case["tag"], case["model"], case["trim"]
        if case["reference"] is None:
            plot_key_transfers(path_error_model(model, tr, name=tag), args.out, tag)
        fig, ax = plt.subplots(figsize=(8, 4))
        for (key, label, controller), style in zip(controllers(model, tr, case["reference"]),
                                                   ("-", ":", "--"), strict=True):
            res = case["run"](controller)
            rows.append({"case": tag, "description": case["description"],
                         "controller": label, "message": res.message, **res.metrics,
                         "max_dolly_slide_m": dolly_slide(res, model)})
            print(f"{tag} {label}: success {res.success} {res.message}", flush=True)
            for i in range(model.n_mbc):
                ax.plot(res.t, res.outputs[f"ey_{i + 1}"], style, color=f"C{i}",
                        label=f"{label} MBC {i + 1}")
            if case["background"] is not None:
                fig_top = path_figure(res, model, background=case["background"])
                save_png(fig_top, args.out / f"{tag}_{key}_topview.png")
        ax.set(xlabel="t [s]", ylabel="lateral offset e_y [m]", title=case["description"])
        ax.grid(True, alpha=0.3)
        ax.legend(ncol=3, fontsize=7)
        fig.savefig(args.out / f"{tag}_closed_loop.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
    lines = ["| case | controller | success | max e_y [m] | rms e_y [m] | settling (3 cm) [s] "
             "| min clearance [m] | min dolly margin [m] | max dolly slide [m] "
             "| max track speed [m/s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['case']} | {r['controller']} | {r['success']} | "
              f"{fmt(r['max_lateral_offset_m'])} | {fmt(r['rms_lateral_offset_m'])} | "
              f"{fmt(r['settling_time_s'])} | {fmt(r.get('min_clearance_m'))} | "
              f"{fmt(r['min_dolly_margin_m'])} | {fmt(r['max_dolly_slide_m'])} | "
              f"{r['max_track_speed_m_s']:.3g} |"
              for r in rows]
    failures = [f"- {r['case']}, {r['controller']}: {r['message']}" for r in rows
                if not r["success"]]
    text = "\n".join(lines + (["", *failures] if failures else [])) + "\n"
    atomic_write_bytes(args.out / "comparison.md", text.encode())
    atomic_write_json(args.out / "comparison.json", rows)
    print(text)
    return rows


if __name__ == "__main__":
    main()
