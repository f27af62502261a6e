"""Pareto fronts of the controller families over their tuning.

Each family's knobs (:mod:`ehas.sweep.tuning`) are sampled by a scrambled Sobol sequence in
log space, every point is one closed-loop run on the nominal car, and the non-dominated
points of the three objectives (all minimised)

- comfort: the heave acceleration peak ``peak_heave_acc`` on the bump, or ISO 2631
  ``iso2631_awz`` on a random road;
- road holding: ``rms_tyre_load_ratio`` (largest per-corner RMS dynamic tyre load over the
  static load);
- stroke: ``max_stroke``;

form the family's front.  The figure shows, per family, every point and the front in the
comfort/road-holding and comfort/stroke planes, the shipped defaults, the limits
(stroke 0.08 m; RMS tyre load 1/3 of static on a random road) and, on the bump, the paper's
Table 4 point: a heave peak 32.5 % below passive (pitch 31.8 %, roll 45.4 %); on a bump a
third panel gives the roll peak against the tyre unloading, with the paper's roll reduction
and the unloading limit (1.1 × passive's).

Every point is also judged against the limits of the run (:func:`ehas.limits.check_limits`,
those of ``ehas check``'s ``constraints.*`` rows): the summary gives, per family, how many
points keep them and the best reduction against passive of each figure among those points,
whether on the front or not (the roll peak, for one, is no objective of the front).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehas.limits import check_limits
from ehas.models.params import SuspensionParams
from ehas.report import save_figure
from ehas.solvers.atomic import check_output_dir
from ehas.studies import StudyConfig, preflight
from ehas.sweep.config import ParetoSettings
from ehas.sweep.engine import run_tasks, uses_forked_workers
from ehas.sweep.samples import stored_unit_samples
from ehas.sweep.space import sample_unit, scale_unit
from ehas.sweep.store import STORE_NAME, RecordStore
from ehas.sweep.task import Task

__all__ = ["non_dominated", "pareto_tasks", "objectives", "run_pareto", "PAPER_REDUCTIONS",
           "reduction_metrics"]

PAPER_REDUCTIONS: Mapping[str, float] = {"peak_heave_acc": 0.325, "peak_pitch_acc": 0.318,
                                         "peak_roll_acc": 0.454}
"""The paper's Table 4: bump peak reductions of its RMPC against passive."""


def reduction_metrics(scenario: str) -> tuple[str, ...]:
    """The figures whose reduction against passive the summary reports for ``scenario``:
    the peaks of Table 4 on a bump, the RMS body accelerations and a_wz on a random road."""
    if scenario.startswith("bump"):
        return tuple(PAPER_REDUCTIONS)
    return ("rms_heave_acc", "rms_pitch_acc", "rms_roll_acc", "iso2631_awz")


def _reductions(record: Mapping[str, Any], passive: Mapping[str, Any],
                scenario: str) -> dict[str, float]:
    return {m: 1.0 - record[m] / passive[m] for m in reduction_metrics(scenario)
            if passive.get(m) and record.get(m) is not None}


def non_dominated(points: np.ndarray) -> np.ndarray:
    """Mask of the non-dominated rows of ``points`` (n, k), every column minimised.

    Row i is dominated when some row j is <= in every column and < in one.  Equal rows
    do not dominate each other (both are kept).
    """
    p = np.asarray(points, float)
    if p.ndim != 2:
        raise ValueError(f"points must be 2-d, got shape {p.shape}")
    keep = np.ones(p.shape[0], bool)
    for i in range(p.shape[0]):
        le = np.all(p <= p[i], axis=1)
        lt = np.any(p < p[i], axis=1)
        keep[i] = not np.any(le & lt)
    return keep


def objectives(scenario: str) -> tuple[str, str, str]:
    """(comfort, road holding, stroke) metric names of a scenario."""
    comfort = "peak_heave_acc" if scenario.startswith("bump") else "iso2631_awz"
    return comfort, "rms_tyre_load_ratio", "max_stroke"


def pareto_tasks(study: StudyConfig, settings: ParetoSettings,
                 controllers: Sequence[str], samples_dir: str | Path | None = None, *,
                 forked: bool = False) -> list[Task]:
    """The shipped default and ``points`` tunings of each controller; passive once.

    With ``samples_dir`` each family's Sobol sample is stored there and read back by a
    rerun (as :func:`ehas.sweep.montecarlo.montecarlo_tasks`); the tasks are the same.
    """
    tasks = [Task("passive", settings.scenario, study.seed, -1, (), (), study)]
    for name in controllers:
        if name.partition("@")[0] == "passive":
            continue
        tasks.append(Task(name, settings.scenario, study.seed, -1, (), (), study))
        knobs = settings.knobs(name)
        if not knobs:
            continue
        lows = np.array([v[0] for v in knobs.values()])
        highs = np.array([v[1] for v in knobs.values()])
        if samples_dir is None:
            unit = sample_unit("sobol", len(knobs), settings.points, settings.seed)
        else:
            unit = stored_unit_samples("sobol", len(knobs), settings.points, settings.seed,
                                       samples_dir, forked=forked)
        values = scale_unit(unit, lows, highs, np.ones(len(knobs), bool))
        for i, row in enumerate(values):
            tuning = tuple((k, float(v)) for k, v in zip(knobs, row, strict=True))
            tasks.append(Task(name, settings.scenario, study.seed, i, (), tuning, study))
    return tasks


def _fronts(records: Sequence[Mapping[str, Any]], scenario: str,
            params: SuspensionParams) -> dict[str, Any]:
    names = objectives(scenario)
    passive = next((r for r in records if r["controller"] == "passive"
                    and r["status"] == "done"), None)
    out: dict[str, Any] = {}
    for controller in dict.fromkeys(r["controller"] for r in records):
        if controller == "passive":
            continue
        runs = [r for r in records if r["controller"] == controller]
        done = [r for r in runs if r["status"] == "done"
                and all(r.get(n) is not None for n in names)]
        default = next((r for r in done if r["tuning"] == "{}"), None)
        pts = np.array([[r[n] for n in names] for r in done]).reshape(-1, 3)
        mask = non_dominated(pts) if len(done) else np.zeros(0, bool)
        verdicts = [check_limits(r, params, scenario, passive) for r in done]
        reductions = [{} if passive is None else _reductions(r, passive, scenario)
                      for r in done]
        front = []
        for r, keep, verdict, red in zip(done, mask, verdicts, reductions, strict=True):
            if not keep:
                continue
            point = {"tuning": json.loads(r["tuning"]), **{n: r[n] for n in names},
                     "limits_ok": verdict.limits_ok,
                     "broken_limits": list(verdict.broken_limits)}
            if passive is not None:
                point["reductions"] = red
            front.append(point)
        front.sort(key=lambda p: p[names[0]])
        entry: dict[str, Any] = {"points": len(runs), "done": len(done),
                                 "failed": sum(r["status"] != "done" for r in runs),
                                 "front": front,
                                 "default": None if default is None else
                                 {n: default[n] for n in names}}
        ok = [red for red, verdict in zip(reductions, verdicts, strict=True)
              if verdict.limits_ok]
        entry["within_limits"] = len(ok)
        if passive is not None:
            entry["best_within_limits"] = {
                m: max((red[m] for red in ok if m in red), default=None)
                for m in reduction_metrics(scenario)}
        if passive is not None and scenario.startswith("bump"):
            def reaches(red: Mapping[str, float]) -> bool:
                return all(red.get(m, -1) >= v for m, v in PAPER_REDUCTIONS.items())

            # over every finished point: the roll peak is no objective of the front, so a
            # point that reaches Table 4 may be dominated in (heave, tyre load, stroke)
            entry["paper_point_reached"] = any(reaches(red) for red in reductions)
            entry["paper_point_reached_within_limits"] = any(reaches(red) for red in ok)
            entry["best_heave_reduction"] = max(
                (p["reductions"].get("peak_heave_acc", -math.inf) for p in front),
                default=None)
        out[controller] = entry
    out["passive"] = None if passive is None else {n: passive[n] for n in names}
    return out


def plot_fronts(records: Sequence[Mapping[str, Any]], fronts: Mapping[str, Any],
                scenario: str, path: Path) -> Path:
    """The figure of the fronts (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    comfort, road, stroke = objectives(scenario)
    bump = scenario.startswith("bump")
    fig, axes = plt.subplots(1, 3 if bump else 2, figsize=(17 if bump else 12, 4.8))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    families = [c for c in fronts if c != "passive"]
    for colour, name in zip(colours * 4, families, strict=False):
        done = [r for r in records if r["controller"] == name and r["status"] == "done"]
        for ax, other in zip(axes[:2], (road, stroke), strict=True):
            ax.scatter([r[other] for r in done], [r[comfort] for r in done], s=10,
                       color=colour, alpha=0.3)
            pts = np.array([[r[other], r[comfort]] for r in done]).reshape(-1, 2)
            if pts.size:
                m = non_dominated(pts)
                f = pts[m][np.argsort(pts[m][:, 0])]
                ax.plot(f[:, 0], f[:, 1], "-o", ms=4, color=colour, label=f"{name} front")
            d = fronts[name]["default"]
            if d is not None:
                ax.plot(d[other], d[comfort], "*", ms=14, color=colour, mec="k",
                        label=f"{name} shipped default")
        if bump:  # the roll peak (no objective) against the tyre unloading (the limit)
            pts = [(r["max_tyre_unload_ratio"], r["peak_roll_acc"]) for r in done
                   if r.get("max_tyre_unload_ratio") is not None
                   and r.get("peak_roll_acc") is not None]
            if pts:
                axes[2].scatter(*zip(*pts, strict=True), s=10, color=colour, alpha=0.5,
                                label=f"{name} points")
            d = next((r for r in done if r["tuning"] == "{}"), None)
            if d is not None:
                axes[2].plot(d["max_tyre_unload_ratio"], d["peak_roll_acc"], "*", ms=14,
                             color=colour, mec="k")
    passive = fronts.get("passive")
    for ax, other in zip(axes[:2], (road, stroke), strict=True):
        if passive is not None:
            ax.plot(passive[other], passive[comfort], "ks", ms=8, label="passive")
            if scenario.startswith("bump"):
                ax.axhline(passive[comfort] * (1 - PAPER_REDUCTIONS[comfort]), color="k",
                           ls=":", label="paper Table 4: heave peak -32.5 %")
        ax.set_ylabel(f"{comfort} (comfort)")
        ax.grid(alpha=0.3)
    axes[0].set_xlabel(f"{road} (road holding)")
    axes[1].set_xlabel(f"{stroke} [m]")
    axes[1].axvline(0.08, color="r", ls="--", label="stroke limit 0.08 m")
    if not bump:
        axes[0].axvline(1 / 3, color="r", ls="--", label="RMS tyre load limit 1/3")
    else:
        unload = next((r["max_tyre_unload_ratio"] for r in records
                       if r["controller"] == "passive" and r["status"] == "done"), None)
        if unload is not None:
            roll = next(r["peak_roll_acc"] for r in records
                        if r["controller"] == "passive" and r["status"] == "done")
            axes[2].plot(unload, roll, "ks", ms=8, label="passive")
            axes[2].axhline(roll * (1 - PAPER_REDUCTIONS["peak_roll_acc"]), color="k",
                            ls=":", label="paper Table 4: roll peak -45.4 %")
            axes[2].axvline(1.1 * unload, color="r", ls="--",
                            label="unloading limit 1.1 x passive")
        axes[2].set_xlabel("max_tyre_unload_ratio (the bump's road-holding limit)")
        axes[2].set_ylabel("peak_roll_acc [rad/s²]")
        axes[2].grid(alpha=0.3)
        axes[2].legend(fontsize=7, loc="best")
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle(f"Pareto fronts on {scenario} (every objective minimised)")
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)


def run_pareto(study: StudyConfig, settings: ParetoSettings, controllers: Sequence[str],
               out_dir: str | Path, *, scheduler: str | None = None,
               workers: int | None = None, progress: bool = True,
               plots: bool = True) -> dict[str, Any]:
    """Run (or resume) the tuning sweep; write ``pareto.json``, ``report.md`` and
    ``pareto_<scenario>.png``; return the summary."""
    from ehas import report
    from ehas.sweep.montecarlo import _json_ready

    # every refusal before the first task: the folder, then each scenario's run (speed,
    # duration, memory, a road that is not flat)
    out = check_output_dir(out_dir, option="--out")
    for scenario in (settings.scenario,):
        preflight(study, scenario)
    store = RecordStore(out / STORE_NAME)
    tasks: list[Task] = []

    def plan() -> list[Task]:  # made in run_tasks: a fresh sweep's cluster starts meanwhile
        tasks.extend(pareto_tasks(study, settings, controllers, store.path,
                                  forked=uses_forked_workers(scheduler, workers)))
        return tasks

    stats = run_tasks(plan, store, scheduler=scheduler, workers=workers, progress=progress,
                      label="pareto")
    store.compact()
    by_key = {r["key"]: r for r in store.records()}
    records = [by_key[k] for k in dict.fromkeys(t.key for t in tasks) if k in by_key]
    fronts = _fronts(records, settings.scenario, study.params)
    figure = None
    if plots and report.plots_enabled():
        figure = str(plot_fronts(records, fronts, settings.scenario,
                                 out / f"pareto_{settings.scenario}.png"))
    summary = _json_ready({"tasks": stats.as_dict(), "store": str(out / STORE_NAME),
                           "scenario": settings.scenario,
                           "objectives": list(objectives(settings.scenario)),
                           "points_per_family": settings.points, "fronts": fronts,
                           "figure": figure, "wall_seconds": stats.wall_seconds,
                           "meta": report.run_meta(params=study.params.name,
                                                   compile=study.compile)})
    report.write_json(summary, out / "pareto.json")
    lines = [f"Tasks: {stats.done} done, {stats.failed} failed, {stats.skipped} skipped. "
             f"Objectives (minimised): {', '.join(objectives(settings.scenario))}.", ""]
    for name, entry in fronts.items():
        if name == "passive" or entry is None:
            continue
        lines.append(f"## {name}: {len(entry['front'])} non-dominated of {entry['done']} "
                     f"finished ({entry['failed']} failed)")
        if "paper_point_reached" in entry:
            lines.append(f"Paper's Table 4 point reached: {entry['paper_point_reached']} "
                         f"(within the limits: {entry['paper_point_reached_within_limits']}); "
                         f"best heave peak reduction on the front: "
                         f"{100 * (entry['best_heave_reduction'] or 0):.1f} %")
        best = entry.get("best_within_limits")
        if best is not None:
            text = ", ".join(f"{m} {'n/a' if v is None else f'{100 * v:.1f} %'}"
                             for m, v in best.items())
            lines.append(f"{entry['within_limits']} of {entry['done']} points keep every "
                         f"limit of this road (stroke, tyre load, force, pressure; the modes' "
                         f"damping is ehas check's); their best reductions against passive: "
                         f"{text}")
        lines += ["", "| tuning | " + " | ".join(objectives(settings.scenario)) + " |",
                  "|---|---|---|---|"]
        for p in entry["front"]:
            vals = " | ".join(f"{p[n]:.4g}" for n in objectives(settings.scenario))
            lines.append(f"| {json.dumps(p['tuning']) if p['tuning'] else 'shipped default'}"
                         f" | {vals} |")
        lines.append("")
    report.write_report(out / "report.md", "ehas pareto", lines)
    return summary
