"""Monte Carlo robustness: every controller over the parameter box and the road seeds.

The design of each controller is made once on the nominal parameters; each task runs it on
one car as built (a sample of the box, :mod:`ehas.sweep.space`) and one road.  The report
gives, per scenario and controller:

- the distribution of every metric (box plots and ECDFs; median, 95th percentile, worst);
- the worst case of each metric and the sample that produced it;
- the probability of breaking each limit of :func:`ehas.checks.constraint_results`
  (stroke ≤ 0.08 m; bump tyre unloading ≤ 1.1 × the passive car's on the *same* car and
  road; random-road RMS dynamic tyre load ≤ 1/3 of static; actuator force ≤ A_p P_s of the
  car as built; pressure margin > 0 for EH actuators), with a 95 % Wilson interval;
- the sensitivity of the key metrics to each parameter: Spearman's rank correlation
  coefficient ρ over the finished samples (monotone effects; ρ² is not a variance share).

The whole controller, the force loop of an EH controller included, is the nominal one
(:mod:`ehas.sweep.task`): its force-loop gains and valve servo use the nominal actuator.
Each design compiles its closed loop once; the sampled car's parameters are a runtime input
of that code.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehas.checks import CheckSettings, constraint_results
from ehas.report import save_figure
from ehas.solvers.atomic import check_output_dir
from ehas.studies import StudyConfig, preflight
from ehas.sweep.config import SweepSettings
from ehas.sweep.engine import SweepStats, run_tasks, uses_forked_workers
from ehas.sweep.samples import stored_unit_samples
from ehas.sweep.space import apply_deviations
from ehas.sweep.store import STORE_NAME, RecordStore
from ehas.sweep.task import Task

__all__ = ["montecarlo_tasks", "analyse", "run_montecarlo", "KEY_METRICS", "wilson_interval",
           "average_ranks", "spearman_rho"]

KEY_METRICS: Mapping[str, tuple[str, ...]] = {
    "bump": ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc", "max_stroke",
             "max_tyre_unload_ratio", "max_actuator_force"),
    "iso": ("iso2631_awz", "rms_heave_acc", "rms_tyre_load_ratio", "max_stroke",
            "max_actuator_force"),
}
"""Metrics whose sensitivity is reported, per scenario kind."""

_LOWER_IS_WORSE = ("min_pressure_margin",)
_META_COLUMNS = ("key", "controller", "scenario", "road_seed", "sample", "tuning",
                 "code_version", "status", "error")


def montecarlo_tasks(study: StudyConfig, settings: SweepSettings,
                     samples_dir: str | Path | None = None, *, forked: bool = False
                     ) -> list[Task]:
    """Every (scenario, controller, sample, road seed) task; passive always included.

    With ``samples_dir`` the parameter sample is stored there and read back by a rerun
    (:func:`ehas.sweep.samples.stored_unit_samples`, drawn in a forked process when
    ``forked``); the tasks are the same either way.
    """
    names = list(dict.fromkeys(("passive",) + tuple(settings.controllers)))
    box = settings.box
    if samples_dir is None:
        deviations = box.sample(settings.samples)
    else:
        deviations = box.deviations(stored_unit_samples(
            box.method, len(box.names), settings.samples, box.seed, samples_dir,
            forked=forked))
    tasks = []
    for scenario in settings.scenarios:
        seeds = settings.road_seeds if scenario.startswith("iso") else settings.road_seeds[:1]
        for name in names:
            for i, row in enumerate(deviations):
                dev = tuple((n, float(d)) for n, d in zip(settings.box.names, row, strict=True))
                for seed in seeds:
                    tasks.append(Task(name, scenario, int(seed), i, dev, (), study))
    return tasks


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion k/n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def average_ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n of a 1-d array, ties sharing the mean of their ranks (as
    ``scipy.stats.rankdata(values, method="average")``); exact in float64."""
    x = np.asarray(values, dtype=float)
    order = np.argsort(x, kind="mergesort")
    ordered = x[order]
    first = np.concatenate(([True], ordered[1:] != ordered[:-1]))
    group = np.cumsum(first) - 1  # the tie group of each sorted value
    bounds = np.flatnonzero(np.concatenate((first, [True])))  # 0-based group starts, n
    mean_rank = 0.5 * (bounds[:-1] + bounds[1:] + 1)  # mean of ranks start+1 .. end
    ranks = np.empty(x.size)
    ranks[order] = mean_rank[group]
    return ranks


def spearman_rho(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation of two finite 1-d samples, neither constant: Pearson's
    correlation of their average ranks, computed as ``scipy.stats.spearmanr(x, y)`` does
    (``numpy.corrcoef`` of the ranked columns).  Here so that the command does not import
    scipy.stats (about 2 s) for it."""
    ranked = np.column_stack((average_ranks(x), average_ranks(y)))
    return float(np.corrcoef(ranked, rowvar=False)[1, 0])


def _metric_names(records: Sequence[Mapping[str, Any]]) -> list[str]:
    names: dict[str, None] = {}
    for r in records:
        for k, v in r.items():
            if k in _META_COLUMNS or k.startswith("d_") or isinstance(v, str):
                continue
            names.setdefault(k, None)
    return list(names)


def _limits(rec: Mapping[str, Any], passive: Mapping[str, Any] | None, study: StudyConfig,
            param_names: Sequence[str], cars: dict[tuple[float, ...], Any],
            settings: CheckSettings) -> list[Any]:
    deviations = tuple(rec[f"d_{n}"] for n in param_names)
    params = cars.get(deviations)
    if params is None:  # one car per sample, shared by its controllers (~2 ms a build)
        params = cars[deviations] = apply_deviations(study.params,
                                                     dict(zip(param_names, deviations,
                                                              strict=True)))
    rows = constraint_results(rec, params, rec["scenario"], settings, passive)
    # an ideal actuator has no pressure margin: that row is not a limit of the run
    return [r for r in rows if r.figure != "n/a"]


def analyse(records: Sequence[Mapping[str, Any]], study: StudyConfig,
            param_names: Sequence[str]) -> dict[str, Any]:
    """Distributions, worst cases, limit probabilities and sensitivities per controller.

    Returns ``{scenario: {controller: {...}}}`` (JSON-ready; missing values are None).
    """
    passive = {(r["scenario"], r["sample"], r["road_seed"]): r for r in records
               if r["controller"] == "passive" and r["status"] == "done"}
    out: dict[str, Any] = {}
    cars: dict[tuple[float, ...], Any] = {}
    limits = CheckSettings()  # the limits of ``ehas check`` (validated once, not per run)
    metric_names = _metric_names(records)
    for scenario in dict.fromkeys(r["scenario"] for r in records):
        out[scenario] = {}
        kind = "bump" if scenario.startswith("bump") else "iso"
        for controller in dict.fromkeys(r["controller"] for r in records
                                        if r["scenario"] == scenario):
            runs = [r for r in records if r["scenario"] == scenario
                    and r["controller"] == controller]
            done = [r for r in runs if r["status"] == "done"]
            failed = [r for r in runs if r["status"] != "done"]
            entry: dict[str, Any] = {"n": len(runs), "done": len(done), "failed": len(failed),
                                     "failures": [{"sample": r["sample"],
                                                   "road_seed": r["road_seed"],
                                                   "error": r["error"][:300]}
                                                  for r in failed[:5]]}
            dist, worst = {}, {}
            for m in metric_names:
                vals = [(r[m], r) for r in done if r.get(m) is not None]
                if not vals:
                    continue
                x = np.array([v for v, _ in vals])
                low_bad = m in _LOWER_IS_WORSE
                i = int(np.argmin(x) if low_bad else np.argmax(x))
                dist[m] = {"mean": float(x.mean()), "std": float(x.std()),
                           "p05": float(np.percentile(x, 5)),
                           "median": float(np.median(x)),
                           "p95": float(np.percentile(x, 95)), "min": float(x.min()),
                           "max": float(x.max())}
                r = vals[i][1]
                worst[m] = {"value": float(x[i]), "sample": r["sample"],
                            "road_seed": r["road_seed"],
                            "deviations": {n: r[f"d_{n}"] for n in param_names}}
            entry["metrics"], entry["worst"] = dist, worst
            broken: dict[str, list[Any]] = {}
            for r in done:
                ref = passive.get((scenario, r["sample"], r["road_seed"]))
                for row in _limits(r, ref, study, param_names, cars, limits):
                    label = row.name.rsplit(".", 1)[-1]
                    limit = row.limit
                    if label == "tyre_load" and kind == "bump" and ref is not None:
                        limit = "<= 1.1 x passive (same car and road)"
                    if label == "force":
                        limit = "<= A_p P_s (car as built)"
                    count = broken.setdefault(label, [0, 0, limit])
                    count[0] += int(not row.passed)
                    count[1] += 1
            # a failed (diverged) run breaks every limit
            entry["limits"] = {}
            for label, (k, n, limit) in broken.items():
                k_all, n_all = k + len(failed), n + len(failed)
                lo, hi = wilson_interval(k_all, n_all)
                entry["limits"][label] = {"limit": limit, "broken": k_all, "n": n_all,
                                          "probability": k_all / n_all if n_all else None,
                                          "ci95": [lo, hi]}
            sens: dict[str, dict[str, float | None]] = {}
            for m in KEY_METRICS[kind]:
                rows = [r for r in done if r.get(m) is not None]
                if len(rows) < 3:
                    continue
                y = np.array([r[m] for r in rows])
                sens[m] = {}
                for n in param_names:
                    x = np.array([r[f"d_{n}"] for r in rows])
                    rho = None
                    if np.ptp(x) > 0 and np.ptp(y) > 0:
                        rho = spearman_rho(x, y)
                    sens[m][n] = rho
            entry["sensitivity"] = sens
            out[scenario][controller] = entry
    return out


def _report_text(analysis: Mapping[str, Any], stats: SweepStats, store: Path,
                 param_names: Sequence[str]) -> str:
    lines = [f"Tasks: {stats.done} done, {stats.failed} failed, {stats.skipped} skipped "
             f"(already in the store). Store: `{store}`.", ""]
    for scenario, runs in analysis.items():
        lines += [f"## {scenario}", "", "| controller | runs | failed | metric | median | "
                  "p95 | worst | worst sample |", "|---|---|---|---|---|---|---|---|"]
        kind = "bump" if scenario.startswith("bump") else "iso"
        for controller, e in runs.items():
            for m in KEY_METRICS[kind]:
                if m not in e["metrics"]:
                    continue
                d, w = e["metrics"][m], e["worst"][m]
                lines.append(f"| {controller} | {e['n']} | {e['failed']} | {m} | "
                             f"{d['median']:.4g} | {d['p95']:.4g} | {w['value']:.4g} | "
                             f"{w['sample']} (seed {w['road_seed']}) |")
        lines += ["", "Probability of breaking each limit (95 % Wilson interval):", "",
                  "| controller | limit | broken / runs | probability | 95 % interval |",
                  "|---|---|---|---|---|"]
        for controller, e in runs.items():
            for label, lim in e["limits"].items():
                lo, hi = lim["ci95"]
                lines.append(f"| {controller} | {label} {lim['limit']} | {lim['broken']} / "
                             f"{lim['n']} | {lim['probability']:.3f} | {lo:.3f} … {hi:.3f} |")
        lines += ["", "Sensitivity: Spearman rank correlation ρ of each metric with each "
                  "parameter deviation.", "",
                  "| controller | metric | " + " | ".join(param_names) + " |",
                  "|---|---|" + "---|" * len(param_names)]
        for controller, e in runs.items():
            for m, row in e["sensitivity"].items():
                cells = ["—" if row[n] is None else f"{row[n]:+.2f}" for n in param_names]
                lines.append(f"| {controller} | {m} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plot_distributions(records: Sequence[Mapping[str, Any]], out_dir: Path) -> list[Path]:
    """Box plots and ECDFs of every metric, one pair of figures per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    names = _metric_names(records)
    for scenario in dict.fromkeys(r["scenario"] for r in records):
        done = [r for r in records if r["scenario"] == scenario and r["status"] == "done"]
        controllers = list(dict.fromkeys(r["controller"] for r in done))
        metrics = [m for m in names if any(r.get(m) is not None for r in done)]
        if not metrics:
            continue
        cols = 4
        rows = math.ceil(len(metrics) / cols)
        for kind in ("box", "ecdf"):
            fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), squeeze=False)
            for ax, m in zip(axes.flat, metrics, strict=False):
                data = [np.array([r[m] for r in done if r["controller"] == c
                                  and r.get(m) is not None]) for c in controllers]
                if kind == "box":
                    ax.boxplot([d if d.size else np.zeros(0) for d in data])
                    ax.set_xticks(range(1, len(controllers) + 1), controllers)
                    ax.tick_params(axis="x", labelrotation=45, labelsize=7)
                else:
                    for c, d in zip(controllers, data, strict=True):
                        if d.size:
                            x = np.sort(d)
                            ax.step(x, np.arange(1, x.size + 1) / x.size, where="post",
                                    label=c)
                    ax.set_ylabel("ECDF")
                    ax.legend(fontsize=6)
                ax.set_title(m, fontsize=8)
                ax.grid(alpha=0.3)
            for ax in list(axes.flat)[len(metrics):]:
                ax.set_visible(False)
            fig.suptitle(f"Monte Carlo on {scenario}")
            fig.tight_layout()
            path = out_dir / f"montecarlo_{scenario}_{kind}.png"
            paths.append(save_figure(fig, path, dpi=100))
    return paths


def run_montecarlo(study: StudyConfig, settings: SweepSettings, out_dir: str | Path, *,
                   scheduler: str | None = None, workers: int | None = None,
                   progress: bool = True, plots: bool = True) -> dict[str, Any]:
    """Run (or resume) the Monte Carlo sweep and write ``report.md``, ``summary.json`` and
    the figures to ``out_dir``; return the summary."""
    from ehas import report

    # every refusal before the first task: the folder, then each scenario's run (speed,
    # duration, memory, a road that is not flat)
    out = check_output_dir(out_dir, option="--out")
    for scenario in settings.scenarios:
        preflight(study, scenario)
    store = RecordStore(out / STORE_NAME)
    tasks: list[Task] = []

    def plan() -> list[Task]:  # made in run_tasks: a fresh sweep's cluster starts meanwhile
        tasks.extend(montecarlo_tasks(study, settings, store.path,
                                      forked=uses_forked_workers(scheduler, workers)))
        return tasks

    stats = run_tasks(plan, store, scheduler=scheduler, workers=workers, progress=progress,
                      label="montecarlo")
    store.compact()
    by_key = {r["key"]: r for r in store.records()}
    records = [by_key[k] for k in dict.fromkeys(t.key for t in tasks) if k in by_key]
    names = settings.box.names
    analysis = analyse(records, study, names)
    figures = []
    if plots and report.plots_enabled():
        figures = [str(p) for p in plot_distributions(records, out)]
    summary = {"tasks": stats.as_dict(), "store": str(out / STORE_NAME),
               "records": len(records), "wall_seconds": stats.wall_seconds,
               "workers": stats.workers,
               "sensitivity_method": "Spearman rank correlation",
               "parameters": {n: list(settings.box.ranges[n]) for n in names},
               "method": settings.box.method, "seed": settings.box.seed,
               "samples": settings.samples, "road_seeds": list(settings.road_seeds),
               "controllers": analysis, "figures": figures,
               "meta": report.run_meta(params=study.params.name, compile=study.compile)}
    summary = _json_ready(summary)
    report.write_json(summary, out / "summary.json")
    report.write_report(out / "report.md", "ehas montecarlo",
                        [_report_text(analysis, stats, out / STORE_NAME, names)])
    return summary


def _json_ready(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.floating | np.integer):
        return _json_ready(value.item())
    return value
