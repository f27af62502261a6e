"""Trade-off of the RMPC law families against the road-holding limits (measured, linear model).

For the force-rate design on the paper's outputs (around the tuned
:func:`~ehas.design.fullcar.rmpc_paper.paper_design`: the force weight q_U and the roll weight
q_φ scaled over a grid) and for the displacement design (around the previous default: q_φ and
R scaled), each law is simulated on the exact sampled-data linear model of
``benchmarks/tune_rmpc_paper.py`` (ideal actuators, road unknown) on bump, bump-paper and
ISO-C.  Written: ``docs/design/rmpc-paper-pareto.csv`` (every point: family, scales, the
reductions against passive, the bump tyre unloading over passive's, the ISO-C RMS tyre load,
the stroke, the worst sampled ζ) and ``docs/design/rmpc-paper-pareto.png`` (bump-paper roll
and ISO-C heave reduction against the ISO-C RMS tyre load, the non-dominated points joined,
the 1/3 limit and the paper's figures marked).

Usage: ``python benchmarks/pareto_rmpc_paper.py [--tuning NAME]`` (the figures of
``docs/design/rmpc-paper.md`` §4a: the default, the shipped ``force-lag`` tuning; its
comparison row: ``--tuning ideal-forces``; ~2 min); prints a JSON summary.  The same front
through the EH actuators: ``benchmarks/pareto_rmpc_eh.py``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import tune_rmpc_defaults as disp  # noqa: E402
import tune_rmpc_paper as paper  # noqa: E402

from ehas.design.fullcar.rmpc_paper import (  # noqa: E402
    TUNINGS,
    displacement_design,
    paper_design,
)
from ehas.models.params import DEFAULT_PRESET, load_preset  # noqa: E402
from ehas.studies import StudyConfig  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "design"
SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)


def _row(family: str, s1: float, s2: float, m: dict, ref: dict, zeta: float) -> dict:
    red = paper.reductions(m, ref)
    return {"family": family, "scale_1": s1, "scale_2": s2, **red,
            "bump_unload_vs_passive": m["bump.unload"] / ref["bump.unload"],
            "bump_paper_unload_vs_passive": m["bump-paper.unload"] / ref["bump-paper.unload"],
            "iso_tyre_rms": m["iso.tyre_rms"],
            "max_stroke": max(m["bump.stroke"], m["bump-paper.stroke"], m["iso.stroke"]),
            "worst_zeta": zeta}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tuning", default="force-lag", choices=list(TUNINGS),
                    help="the paper_design tuning scaled (docs/design/rmpc-paper.md §4a: "
                    "the default)")
    args = ap.parse_args(argv)
    params = load_preset(DEFAULT_PRESET)
    ev = paper.RateEvaluator(params, StudyConfig(params=params))
    dt = paper.base.CONTROL_DT
    ref = ev.rate_metrics(np.zeros((4, 14)), -np.eye(4) / dt)
    rows = []
    t0 = time.perf_counter()
    base_p = paper_design(args.tuning)
    for s1 in SCALES:  # force weight q_U
        for s2 in SCALES:  # roll weight q_phi
            q = list(base_p.output_weights)
            q[2] *= s2
            q[7:] = [v * s1 for v in q[7:]]
            kx, ku = paper.law_gains(params, paper_design(args.tuning,
                                                             output_weights=tuple(q)))
            rows.append(_row("force-rate (eq. 7 outputs)", s1, s2, ev.rate_metrics(kx, ku),
                             ref, ev.worst_damping(kx, ku)))
    base_d = displacement_design()
    for s1 in SCALES:  # input weight R
        for s2 in (0.5, 1.0, 4.0, 16.0, 43.0):  # roll weight q_phi (43 x: 0.2)
            q = list(base_d.output_weights)
            q[2] *= s2
            d = displacement_design(output_weights=tuple(q), input_weight=base_d.input_weight
                                    * s1)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                gain, _ = disp._gain(params, d)
            rows.append(_row("force level, displacements", s1, s2,
                             ev.rate_metrics(gain / dt, -np.eye(4) / dt), ref,
                             ev.worst_damping(gain / dt, -np.eye(4) / dt)))
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "rmpc-paper-pareto.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary: dict[str, object] = {"points": len(rows), "seconds": time.perf_counter() - t0,
                                  "loadavg": os.getloadavg()}
    for fam in {r["family"] for r in rows}:
        ok = [r for r in rows if r["family"] == fam and r["iso_tyre_rms"] <= 1 / 3
              and r["bump_unload_vs_passive"] <= 1.1 and r["bump_paper_unload_vs_passive"] <= 1.1
              and r["max_stroke"] <= 0.08 and r["worst_zeta"] >= 0.1]
        best = {k: max((r[k] for r in ok), default=None) for k in (
            "bump.peak_roll_acc", "bump-paper.peak_roll_acc", "iso.rms_heave_acc",
            "bump.peak_heave_acc", "bump.peak_pitch_acc")}
        summary[fam] = {"within_limits": len(ok), "best_within_limits": best}
    _plot(rows)
    json.dump(summary, sys.stdout, indent=1, default=float)
    print()
    return 0


def _front(pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Non-dominated points: lower tyre load, larger reduction."""
    out, best = [], -np.inf
    for x, y in sorted(pts):
        if y > best:
            out.append((x, y))
            best = y
    return out


def _plot(rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, target, label in ((axes[0], "bump-paper.peak_roll_acc", 45.4,
                                    "bump-paper peak roll reduction [%]"),
                                   (axes[1], "iso.rms_heave_acc", 30.0,
                                    "ISO-C RMS heave reduction [%]")):
        for fam, marker in (("force-rate (eq. 7 outputs)", "o"),
                            ("force level, displacements", "s")):
            sel = [r for r in rows if r["family"] == fam and r["worst_zeta"] >= 0.1
                   and r["bump_paper_unload_vs_passive"] <= 1.1 and r["max_stroke"] <= 0.08]
            pts = [(r["iso_tyre_rms"], r[key]) for r in sel if np.isfinite(r[key])
                   and r[key] > -100]
            if not pts:
                continue
            ax.scatter(*zip(*pts, strict=True), marker=marker, alpha=0.5, label=fam)
            fr = _front(pts)
            ax.plot(*zip(*fr, strict=True), "-", lw=1)
        ax.axvline(1 / 3, color="k", ls="--", lw=1, label="limit: RMS tyre load 1/3")
        ax.axhline(target, color="r", ls=":", lw=1.5, label=f"paper / target {target} %")
        ax.set_xlabel("ISO-C RMS dynamic tyre load / static")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle("RMPC law families against road holding (linear model, ideal actuators, "
                 "modes ζ ≥ 0.1, bump unloading ≤ 1.1 × passive)", fontsize=9)
    fig.tight_layout()
    fig.savefig(OUT / "rmpc-paper-pareto.png", dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
