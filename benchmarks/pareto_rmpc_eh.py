"""The shipped RMPC's tuning front through the EH actuators, from ``ehas pareto`` runs.

Reads the output folders of ``ehas pareto --controllers rmpc`` (per preset and sweep, one
per scenario: ``bump``, ``bump-paper``, ``iso-C``, with the same ``--points``, ``[pareto]``
seed and ranges, so that the three hold the same tunings; several sweeps of a preset add
up), joins each tuning's three runs and judges it against every limit of ``ehas check``'s
``constraints.*`` rows (:func:`ehas.limits.check_limits`: stroke ≤ 0.08 m, bump tyre
unloading ≤ 1.1 × passive's, ISO-C RMS tyre load ≤ 1/3, force, pressure) and the damping
limit ζ ≥ 0.1 of the worst closed-loop mode of the design model (the nominal law on the car
with ideal forces, as ``benchmarks/robust_rmpc_paper.py``'s ``worst_zeta``; the EH loop's
modes are ``ehas check``'s, for the shipped design).

Written: ``docs/design/rmpc-paper-pareto-eh.csv`` (every tuning: preset, knobs, the
reductions against passive, the limit figures, the broken limits) and
``docs/design/rmpc-paper-pareto-eh.png`` (per preset: bump-paper and bump roll against
the binding road-holding figures, ISO-C RMS heave against the ISO-C RMS tyre load; the
limits, the paper's figures and the shipped default marked).

Usage::

    ehas pareto --controllers rmpc --points 32 --scenario SCEN --config PRESET.toml \\
        --out DIR/PRESET-SCEN --workers 1        # for each preset and scenario
    python benchmarks/pareto_rmpc_eh.py DIR/*    # prints a JSON summary

(docs/design/rmpc-paper.md §4 gives the configuration files.)
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import tune_rmpc_paper as tune_paper  # noqa: E402

from ehas.design.fullcar.force_loop import force_block  # noqa: E402
from ehas.design.fullcar.rmpc import closed_loop_modes  # noqa: E402
from ehas.limits import check_limits  # noqa: E402
from ehas.models.params import load_preset  # noqa: E402
from ehas.models.vehicle import FullCar  # noqa: E402
from ehas.sweep.store import STORE_NAME, RecordStore  # noqa: E402
from ehas.sweep.tuning import design_for  # noqa: E402

__all__ = ["SCENARIOS", "TARGETS", "criterion", "join_runs", "main"]

OUT = Path(__file__).resolve().parents[1] / "docs" / "design"
SCENARIOS = ("bump", "bump-paper", "iso-C")
TARGETS = {"bump.peak_heave_acc": 32.5, "bump.peak_pitch_acc": 31.8,
           "bump.peak_roll_acc": 45.4, "bump-paper.peak_heave_acc": 32.5,
           "bump-paper.peak_pitch_acc": 31.8, "bump-paper.peak_roll_acc": 45.4,
           "iso-C.rms_heave_acc": 30.0}
"""The issue's targets [% below passive]: Table 4 on both bumps, 30 % ISO-C RMS heave."""
ZETA_LIMIT = 0.1
CONTROL_DT = 1e-3


def _load(folder: Path) -> tuple[str, str, list[dict[str, Any]]]:
    """(preset, scenario, records) of one ``ehas pareto`` folder; its configuration file
    must select a preset and change no parameter (the name records the preset only)."""
    summary = json.loads((folder / "pareto.json").read_text())
    name = summary["meta"]["params"]
    match = re.search(r"\(preset ([\w-]+)\)", name)
    return (match.group(1) if match else name, summary["scenario"],
            RecordStore(folder / STORE_NAME).records())


def join_runs(folders: list[Path]) -> list[dict[str, Any]]:
    """One row per (preset, tuning) with the three scenarios' figures and limits."""
    by_preset: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for folder in folders:  # several sweeps (boxes, seeds) of one preset add up
        preset, scenario, records = _load(folder)
        by_preset.setdefault(preset, {}).setdefault(scenario, []).extend(records)
    rows = []
    for preset, runs in by_preset.items():
        missing = [s for s in SCENARIOS if s not in runs]
        if missing:
            raise SystemExit(f"pareto_rmpc_eh: preset {preset}: no run of {missing}")
        params = load_preset(preset)
        passive = {s: next(r for r in runs[s] if r["controller"] == "passive") for s in runs}
        tunings = list(dict.fromkeys(r["tuning"] for r in runs["bump"]
                                     if r["controller"] != "passive"))
        for tuning in tunings:
            row: dict[str, Any] = {"preset": preset, **json.loads(tuning),
                                   "shipped": tuning == "{}"}
            broken: list[str] = []
            raw: dict[str, float] = {}
            for s in SCENARIOS:
                rec = next((r for r in runs[s] if r["controller"] != "passive"
                            and r["tuning"] == tuning), None)
                if rec is None or rec["status"] != "done":
                    broken.append(f"{s}: run failed")
                    continue
                for m in ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc",
                          "rms_heave_acc"):
                    row[f"{s}.{m}"] = 100.0 * (1.0 - rec[m] / passive[s][m])
                row[f"{s}.unload_vs_passive"] = (rec["max_tyre_unload_ratio"]
                                                 / passive[s]["max_tyre_unload_ratio"])
                row[f"{s}.tyre_rms"] = rec["rms_tyre_load_ratio"]
                row[f"{s}.stroke"] = rec["max_stroke"]
                row[f"{s}.max_force"] = rec["max_actuator_force"]
                raw.update(_objective_keys(s, rec))
                verdict = check_limits(rec, params, s, passive[s])
                broken += [f"{s}: {n}" for n in verdict.broken_limits]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ctrl = design_for("rmpc-nominal", params, CONTROL_DT, json.loads(tuning))
            if ctrl is None:  # the shipped default: the same design, no knob given
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    ctrl = design_for("rmpc-nominal", params, CONTROL_DT, {"q_roll": 1.0})
            modes = closed_loop_modes(force_block(ctrl), FullCar(params.vehicle),
                                      sample_time=ctrl.sample_time, warn=False)
            row["worst_zeta"] = float(modes.worst_mode[1]) if modes.stable else -1.0
            if row["worst_zeta"] < ZETA_LIMIT:
                broken.append("zeta")
            row["broken_limits"] = "; ".join(broken)
            row["limits_ok"] = not broken
            ref = {k: v for s in SCENARIOS for k, v in _objective_keys(s, passive[s]).items()}
            complete = len(raw) == len(ref)
            row["criterion"] = criterion(raw, ref, row["worst_zeta"]) if complete else None
            row["criterion_shortfall"] = (criterion(raw, ref, row["worst_zeta"],
                                                    penalties=False) if complete else None)
            rows.append(row)
            print(f"{preset} {tuning}: {row['broken_limits'] or 'within limits'}",
                  file=sys.stderr, flush=True)
    return rows


def criterion(metrics: dict[str, float], passive: dict[str, float], zeta: float,
              penalties: bool = True) -> float:
    """The tuning criterion of ``benchmarks/tune_rmpc_paper.py`` (its ``objective``: the
    shortfalls from the targets and its penalties with margins) on the EH figures; lower is
    better.  ``metrics`` and ``passive`` carry its keys (``bump.peak_heave_acc``, …,
    ``bump.unload``, ``bump.stroke``, ``iso.rms_heave_acc``, ``iso.tyre_rms``,
    ``iso.stroke``).  ``penalties=False``: the shortfall part alone (the penalised figures
    set to zero and ζ to 1, inside every margin), for points judged by the limits
    themselves."""
    if not penalties:
        metrics = {k: 0.0 if k.endswith((".unload", ".stroke", ".tyre_rms")) else v
                   for k, v in metrics.items()}
        zeta = 1.0
    return float(tune_paper.objective(metrics, passive, zeta)[0])


def _objective_keys(scenario: str, record: dict[str, Any]) -> dict[str, float]:
    name = "iso" if scenario == "iso-C" else scenario
    out = {f"{name}.{m}": record[m] for m in ("peak_heave_acc", "peak_pitch_acc",
                                              "peak_roll_acc", "rms_heave_acc")}
    out[f"{name}.unload"] = record["max_tyre_unload_ratio"]
    out[f"{name}.tyre_rms"] = record["rms_tyre_load_ratio"]
    out[f"{name}.stroke"] = record["max_stroke"]
    return out


def _both_presets(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The tunings within every limit on every preset, ranked by the criterion's sum over
    the presets (with its penalties, and by its shortfall part alone)."""
    presets = list(dict.fromkeys(r["preset"] for r in rows))
    by_tuning: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        key = json.dumps({k: r[k] for k in ("horizon", "q_roll", "q_deflection")
                          if k in r and not r["shipped"]}, sort_keys=True)
        by_tuning.setdefault(key, []).append(r)
    points = []
    for key, group in by_tuning.items():
        if len(group) == len(presets) and all(r["limits_ok"] for r in group):
            points.append({"tuning": json.loads(key), "shipped": group[0]["shipped"],
                           "criterion_sum": sum(r["criterion"] for r in group),
                           "shortfall_sum": sum(r["criterion_shortfall"] for r in group)})
    out: dict[str, Any] = {"within_limits_on_every_preset": len(points),
                           "shipped": next((e for e in points if e["shipped"]), None)}
    for name in ("criterion_sum", "shortfall_sum"):
        out[f"ranked_by_{name}"] = sorted(points, key=lambda e: e[name])[:5]
    return out


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"every_preset": _both_presets(rows)}
    for preset in dict.fromkeys(r["preset"] for r in rows):
        sel = [r for r in rows if r["preset"] == preset]
        ok = [r for r in sel if r["limits_ok"]]
        best = {k: max((r[k] for r in ok), default=None) for k in TARGETS}
        roll = max(ok, key=lambda r: min(r["bump.peak_roll_acc"],
                                         r["bump-paper.peak_roll_acc"]), default=None)
        out[preset] = {
            "points": len(sel), "within_limits": len(ok),
            "best_within_limits": best,
            "targets_met_within_limits": [k for k, v in best.items()
                                          if v is not None and v >= TARGETS[k]],
            "all_targets_by_one_point": any(all(r[k] >= v for k, v in TARGETS.items())
                                            for r in ok),
            "best_roll_point_within_limits": roll,
            "shipped": next(r for r in sel if r["shipped"]),
        }
    return out


def _plot(rows: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("bump-paper.unload_vs_passive", "bump-paper.peak_roll_acc", 1.1, 45.4,
               "bump-paper tyre unloading / passive", "bump-paper roll peak reduction [%]",
               -100.0),
              ("iso-C.tyre_rms", "bump.peak_roll_acc", 1 / 3, 45.4,
               "ISO-C RMS tyre load / static", "bump roll peak reduction [%]", -40.0),
              ("iso-C.tyre_rms", "iso-C.rms_heave_acc", 1 / 3, 30.0,
               "ISO-C RMS tyre load / static", "ISO-C RMS heave reduction [%]", -40.0))
    presets = list(dict.fromkeys(r["preset"] for r in rows))
    fig, axes = plt.subplots(len(presets), 3, figsize=(14, 3.6 * len(presets)),
                             squeeze=False)
    for row_axes, preset in zip(axes, presets, strict=True):
        sel = [r for r in rows if r["preset"] == preset and "iso-C.tyre_rms" in r
               and "bump.peak_roll_acc" in r]
        for ax, (xk, yk, xlim, target, xl, yl, floor) in zip(row_axes, panels, strict=True):
            for ok, style in ((True, {"color": "C0", "label": "within every limit"}),
                              (False, {"facecolors": "none", "edgecolors": "C3",
                                       "label": "breaks a limit"})):
                pts = [(r[xk], r[yk]) for r in sel if r["limits_ok"] is ok]
                if pts:
                    ax.scatter(*zip(*pts, strict=True), s=18, **style)
            pts = sorted((r[xk], r[yk]) for r in sel)
            front, best = [], -np.inf  # non-dominated: lower x, larger reduction
            for x, y in pts:
                if y > best:
                    front.append((x, y))
                    best = y
            ax.plot(*zip(*front, strict=True), "-", color="0.5", lw=1, label="front")
            low = sum(y < floor for _, y in pts)
            ax.set_ylim(floor, max(max(y for _, y in pts), target) + 5.0)
            if low:
                ax.annotate(f"{low} points below {floor:g} %", (0.02, 0.02),
                            xycoords="axes fraction", fontsize=7)
            ship = next((r for r in sel if r["shipped"]), None)
            if ship is not None:
                ax.plot(ship[xk], ship[yk], "*", ms=14, color="gold", mec="k",
                        label="shipped rmpc")
            ax.axvline(xlim, color="r", ls="--", lw=1, label="limit")
            ax.axhline(target, color="k", ls=":", lw=1.5,
                       label=f"paper / target {target} %")
            ax.set_xlabel(xl)
            ax.set_ylabel(yl)
            ax.set_title(preset, fontsize=9)
            ax.grid(alpha=0.3)
        row_axes[0].legend(fontsize=7, loc="best")
    fig.suptitle("rmpc tuning (horizon, q_roll, q_deflection; ehas pareto) through the EH "
                 "actuators, road unknown; limits: strokes, tyre loads, ζ ≥ 0.1", fontsize=9)
    fig.tight_layout()
    fig.savefig(OUT / "rmpc-paper-pareto-eh.png", dpi=80)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path, help="ehas pareto output folders")
    args = ap.parse_args(argv)
    rows = join_runs(args.folders)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "rmpc-paper-pareto-eh.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    _plot(rows)
    json.dump({"summary": _summary(rows), "loadavg": os.getloadavg()}, sys.stdout,
              indent=1, default=lambda v: float(v) if isinstance(v, np.floating) else str(v))
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
