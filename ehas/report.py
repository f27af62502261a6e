"""Tables, figures, Markdown, HTML and JSON reports of comparison studies.

The report of ``ehas compare`` (:func:`write_compare_report`) concludes first: a summary
block gives, per controller, the verdict against passive on each headline figure (peak
body accelerations on a bump, RMS on a random road) and against the limits
(:mod:`ehas.limits`), then the paper's Table 4 beside ehas's figures; the detailed tables
follow, with every broken limit marked ✗, and every figure is linked.  ``report.html`` is
the same report as one self-contained file (figures embedded as base64 PNG), which opens
offline in any browser.

Figures: Figs. 3–5 of the paper as three stacked axes (heave, pitch, roll) per scenario,
passive and at most four named controllers in the Okabe–Ito colour-blind-safe palette, ideal
actuators in a separate figure, dashed; on a random road the power spectral densities of
the body accelerations with the ISO 2631 weighting overlaid, and RMS bar charts.

The JSON shape is the contract of docs/conventions.md::

    {"scenarios": {SCENARIO: {"controllers": {CONTROLLER: {METRIC: value}}}},
     "meta": {...}}

Metrics that do not apply (the pressure margin of an ideal actuator) are ``null``.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehas.metrics import METRIC_NAMES, percent_change
from ehas.solvers.atomic import atomic_write, write_text

__all__ = ["results_dict", "peak_table", "detail_table", "write_report", "write_json",
           "plot_time_histories", "plot_reductions", "plot_psd", "plot_rms_bars",
           "run_meta", "plots_enabled", "format_metrics", "summary_block", "paper_block",
           "write_compare_report", "markdown_to_html", "write_html", "PAPER_TABLE4",
           "PALETTE", "pick_controllers", "headline_keys", "is_random_road", "save_figure",
           "clean_json", "change_or_none", "fault_table", "faults_block"]

PEAK_KEYS = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc")
RMS_KEYS = ("rms_heave_acc", "rms_pitch_acc", "rms_roll_acc")
DETAIL_KEYS = ("rms_heave_acc", "iso2631_awz", "max_stroke", "max_tyre_load_ratio",
               "max_tyre_unload_ratio", "rms_tyre_load_ratio", "max_actuator_force",
               "min_pressure_margin",
               "control_step_time_median")
_UNITS = {"peak_heave_acc": "m/s²", "peak_pitch_acc": "rad/s²", "peak_roll_acc": "rad/s²",
          "rms_heave_acc": "m/s²", "rms_pitch_acc": "rad/s²", "rms_roll_acc": "rad/s²",
          "iso2631_awz": "m/s²", "max_stroke": "m", "max_tyre_load_ratio": "-",
          "max_tyre_unload_ratio": "-", "rms_tyre_load_ratio": "-",
          "max_actuator_force": "N", "min_pressure_margin": "MPa",
          "control_step_time_median": "µs", "clip_count": "-"}


def plots_enabled() -> bool:
    """False when ``EHAS_NO_PLOTS`` is set (tests and notebooks in CI)."""
    return not os.environ.get("EHAS_NO_PLOTS")


def run_meta(**extra: Any) -> dict[str, Any]:
    """Versions, platform and time of a run, for ``results.json``."""
    import casadi
    import osqp

    import ehas

    meta = {"ehas": ehas.__version__, "casadi": casadi.__version__,
            "osqp": getattr(osqp, "__version__", "unknown"), "numpy": np.__version__,
            "python": platform.python_version(),
            "time": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}
    meta.update(extra)
    return meta


def _clean(value: Any) -> Any:
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def results_dict(metrics: Mapping[str, Mapping[str, Mapping[str, Any]]],
                 meta: Mapping[str, Any]) -> dict[str, Any]:
    """The ``results.json`` document from ``{scenario: {controller: metrics}}``."""
    return {"scenarios": {s: {"controllers": {c: {k: _clean(v) for k, v in m.items()}
                                              for c, m in ctrl.items()}}
                          for s, ctrl in metrics.items()},
            "meta": dict(meta)}


def write_json(doc: Mapping[str, Any], path: str | Path, *, option: str = "--out") -> Path:
    """Write ``doc`` as JSON (no NaN) through a temporary file and an atomic rename."""
    return write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n", option=option)


def save_figure(fig: Any, path: Path, *, option: str = "--out", dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG through a temporary file and an atomic rename, then
    close it (also when the write fails), so that a long study does not pile up figures."""
    try:
        return atomic_write(path, lambda handle: fig.savefig(handle, format="png", dpi=dpi),
                            option=option)
    finally:
        _pyplot().close(fig)


def change_or_none(value: Any, reference: Any) -> float | None:
    """The % change against ``reference``, or None where it is undefined (a metric that
    does not apply, or a zero reference: e.g. passive on a road that never excites it)."""
    if value is None or reference is None or reference == 0:
        return None
    return percent_change(value, reference)


def clean_json(value: Any) -> Any:
    """``value`` as plain JSON: numpy scalars and arrays as Python numbers and lists,
    non-finite floats as None, mappings and sequences element by element, anything else
    as its text."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | float | np.integer | np.floating):
        return _clean(value)
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, np.ndarray):
        return clean_json(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): clean_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean_json(v) for v in value]
    return str(value)


def _fmt(key: str, value: Any) -> str:
    if value is None:
        return "—"
    if key == "min_pressure_margin":
        return f"{value / 1e6:.2f}"
    if key == "control_step_time_median":
        return f"{value * 1e6:.1f}"
    if key in ("max_actuator_force", "clip_count"):
        return f"{value:.0f}"
    return f"{value:.4g}"


def _change(value: Any, reference: Any) -> str:
    if value is None or reference is None or reference == 0:
        return ""
    return f" ({percent_change(value, reference):+.1f} %)"


def is_random_road(scenario: str) -> bool:
    """True for the ISO 8608 random roads (``iso-A`` … ``iso-H``)."""
    return scenario.startswith("iso-")


def headline_keys(scenario: str) -> tuple[str, str, str]:
    """The headline figures of a scenario: peaks on a bump, RMS on a random road."""
    return RMS_KEYS if is_random_road(scenario) else PEAK_KEYS


_LIMIT_METRIC = {"stroke": "max_stroke", "force": "max_actuator_force",
                 "pressure_margin": "min_pressure_margin", "pressure_clip": "clip_count"}


def _limit_metric(limit: str, scenario: str) -> str:
    if limit == "tyre_load":
        return "rms_tyre_load_ratio" if is_random_road(scenario) else "max_tyre_unload_ratio"
    return _LIMIT_METRIC[limit]


def _broken(m: Mapping[str, Any]) -> list[str]:
    return list(m.get("broken_limits") or ())


def peak_table(scenario: str, metrics: Mapping[str, Mapping[str, Any]],
               keys: Sequence[str] | None = None) -> str:
    """Table-4-style Markdown table of the headline figures with % change against passive.

    Peaks on a bump, RMS on a random road (:func:`headline_keys`) unless ``keys`` is given.
    """
    keys = tuple(keys or headline_keys(scenario))
    kind = "RMS" if keys[0].startswith("rms") else "peak"
    ref = metrics.get("passive", {})
    head = ("| controller | " + " | ".join(f"{k} [{_UNITS[k]}]" for k in keys) + " |")
    lines = [f"### {scenario}: {kind} body accelerations", "", head,
             "|---" * (len(keys) + 1) + "|"]
    for name, m in metrics.items():
        cells = [_fmt(k, m.get(k)) + ("" if name == "passive" else _change(m.get(k), ref.get(k)))
                 for k in keys]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def detail_table(scenario: str, metrics: Mapping[str, Mapping[str, Any]],
                 extra: Mapping[str, Mapping[str, float]] | None = None) -> str:
    """RMS, weighted RMS, limits and step time per controller; broken limits marked ✗."""
    keys = (*DETAIL_KEYS, "clip_count")
    head = ("| controller | " + " | ".join(f"{k} [{_UNITS[k]}]" for k in keys)
            + " | limits |")
    lines = [f"### {scenario}: ride, limits and cost", "", head,
             "|---" * (len(keys) + 2) + "|"]
    ref = metrics.get("passive", {})
    for name, m in metrics.items():
        marked = {_limit_metric(b, scenario) for b in _broken(m)}
        cells = []
        for k in keys:
            cell = _fmt(k, m.get(k))
            if k == "rms_heave_acc" and name != "passive":
                cell += _change(m.get(k), ref.get(k))
            if k in marked:
                cell = f"**{cell} ✗**"
            cells.append(cell)
        broken = _broken(m)
        verdict = ("✗ " + ", ".join(broken)) if broken else ("ok" if "limits_ok" in m else "—")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {verdict} |")
    lines.append("")
    lines.append("✗: a broken limit (stroke ≤ 0.08 m; tyre unloading ≤ 1.1 × passive's on a "
                 "bump, RMS dynamic tyre load ≤ 1/3 of static on a random road; |force| ≤ "
                 "A_p P_s; pressure margin > 0 and no pressure clip); see `ehas.limits`.")
    if extra:
        for label, values in extra.items():
            lines.append("")
            lines.append(f"{label}: " + ", ".join(f"{k} = {v:.4g}" for k, v in values.items()))
    return "\n".join(lines)


def format_metrics(metrics: Mapping[str, Any]) -> str:
    """One metric per line, for ``ehas simulate``."""
    lines = []
    for k in (*METRIC_NAMES, "clip_count"):
        if k in metrics:
            unit = _UNITS.get(k, "")
            lines.append(f"{k:28s} {_fmt(k, metrics[k]):>12s} {unit}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- figures

PALETTE: Mapping[str, str] = {
    "passive": "#000000",
    "rmpc": "#D55E00",            # vermillion
    "qp-mpc-preview": "#0072B2",  # blue
    "lqr": "#009E73",             # bluish green
    "skyhook": "#E69F00",         # orange
    "rmpc-nominal": "#CC79A7",    # reddish purple
    "qp-mpc": "#56B4E9",          # sky blue
}
"""Okabe–Ito colours, one per controller (its ``@ideal`` twin shares it, dashed)."""
_SPARE = ("#F0E442", "#999999")
_PREFERRED = ("rmpc", "qp-mpc-preview", "lqr", "skyhook", "rmpc-nominal", "qp-mpc")
_AXES = (("heave", "heave acc. [m/s²]", 0, "Wk"), ("pitch", "pitch acc. [rad/s²]", 1, "We"),
         ("roll", "roll acc. [rad/s²]", 2, "We"))


def _colour(name: str, index: int = 0) -> str:
    base = name.split("@", 1)[0]
    return PALETTE.get(base, _SPARE[index % len(_SPARE)])


def _file_part(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in name.replace("@", "-"))


def pick_controllers(names: Sequence[str], *, ideal: bool = False, limit: int = 4
                     ) -> list[str]:
    """At most ``limit`` active controllers of ``names`` for a figure, named ones first.

    ``ideal`` picks the ``@ideal`` runs, otherwise those through the EH actuators.
    """
    pool = [n for n in names if n != "passive" and n.endswith("@ideal") == ideal]
    order = {n: i for i, n in enumerate(_PREFERRED)}
    pool.sort(key=lambda n: order.get(n.split("@", 1)[0], len(order)))
    return pool[:limit]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_time_histories(results: Mapping[str, Any], scenario: str, out_dir: Path,
                        reference: str = "passive", *, controllers: Sequence[str] | None = None,
                        filename: str | None = None, title: str | None = None) -> list[Path]:
    """Figs. 3–5 of the paper: heave, pitch and roll acceleration on three stacked axes.

    Parameters
    ----------
    results : mapping
        ``{controller: RunOutcome}`` of one scenario.
    scenario : str
    out_dir : Path
    reference : str
        The reference run drawn in black (``""`` for none).
    controllers : sequence of str, optional
        The runs to draw besides the reference (default :func:`pick_controllers`: at most
        four through the EH actuators).  ``@ideal`` runs are drawn dashed.
    filename : str, optional
        Default ``"{scenario}_body_acc.png"``.

    Returns
    -------
    list of Path
        The figure written (one file).
    """
    plt = _pyplot()
    names = list(controllers) if controllers is not None else pick_controllers(list(results))
    fig, axes = plt.subplots(3, 1, figsize=(8.6, 6.6), sharex=True)
    ref = results.get(reference) if reference else None
    for ax, (_short, label, idx, _w) in zip(axes, _AXES, strict=True):
        if ref is not None:
            ax.plot(ref.result.time, ref.result.signals["body_acc"][:, idx], color="#000000",
                    lw=1.5, label=reference)
        for i, name in enumerate(names):
            outcome = results[name]
            ax.plot(outcome.result.time, outcome.result.signals["body_acc"][:, idx],
                    color=_colour(name, i), lw=1.1,
                    ls="--" if name.endswith("@ideal") else "-", label=name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(title or f"{scenario}: body accelerations")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right center", fontsize=8, frameon=False)
    fig.set_layout_engine("constrained")
    path = out_dir / (filename or f"{_file_part(scenario)}_body_acc.png")
    save_figure(fig, path)
    return [path]


def _weighting_magnitude(name: str, freq: np.ndarray) -> np.ndarray:
    from ehas.metrics import iso2631_weighting

    zeros, poles, gain = iso2631_weighting(name)
    s = 2j * np.pi * freq
    num = gain * np.prod([s - z for z in zeros], axis=0)
    den = np.prod([s - p for p in poles], axis=0)
    return np.abs(num / den)


def plot_psd(results: Mapping[str, Any], scenario: str, out_dir: Path,
             reference: str = "passive", *, controllers: Sequence[str] | None = None,
             filename: str | None = None, nperseg_seconds: float = 4.0) -> Path:
    """Welch power spectral densities of the body accelerations, ISO 2631 weighting overlaid.

    Heave is overlaid with W_k, pitch and roll with W_e (the magnitude |W(j2πf)| on the right
    axis), 0.5–80 Hz.  Segments of ``nperseg_seconds`` [s] (Hann window, half overlap).
    """
    from scipy.signal import welch

    plt = _pyplot()
    names = list(controllers) if controllers is not None else pick_controllers(list(results))
    runs = ([reference] if reference and reference in results else []) + names
    fig, axes = plt.subplots(3, 1, figsize=(8.6, 7.0), sharex=True)
    for ax, (short, label, idx, wname) in zip(axes, _AXES, strict=True):
        for i, name in enumerate(runs):
            r = results[name].result
            fs = 1.0 / float(r.time[1] - r.time[0])
            f, pxx = welch(r.signals["body_acc"][:, idx], fs=fs,
                           nperseg=min(r.time.size, int(nperseg_seconds * fs)))
            keep = (f >= 0.5) & (f <= 80.0)
            ax.loglog(f[keep], pxx[keep], color=_colour(name, i),
                      lw=1.5 if name == reference else 1.1,
                      ls="--" if name.endswith("@ideal") else "-", label=name)
        ax.set_ylabel(f"PSD {short}\n[({label.split('[')[1][:-1]})²/Hz]")
        ax.grid(alpha=0.3, which="both")
        twin = ax.twinx()
        freq = np.logspace(np.log10(0.5), np.log10(80.0), 200)
        twin.semilogx(freq, _weighting_magnitude(wname, freq), color="#777777", ls=":", lw=1.4,
                      label=f"ISO 2631 {wname} (right axis)")
        twin.set_ylabel(f"|{wname}|")
        twin.set_ylim(0, 1.2)
    axes[-1].set_xlabel("frequency [Hz]")
    axes[0].set_title(f"{scenario}: PSD of the body accelerations")
    handles, labels = axes[0].get_legend_handles_labels()
    handles += [plt.Line2D([], [], color="#777777", ls=":", lw=1.4)]
    labels += ["ISO 2631 weighting |W| (right axes)"]
    fig.legend(handles, labels, loc="outside right center", fontsize=8, frameon=False)
    fig.set_layout_engine("constrained")
    path = out_dir / (filename or f"{_file_part(scenario)}_psd.png")
    return save_figure(fig, path)


def plot_rms_bars(metrics: Mapping[str, Mapping[str, Any]], scenario: str, out_dir: Path,
                  *, filename: str | None = None) -> Path:
    """RMS heave, pitch and roll acceleration per controller (passive first), as bars."""
    plt = _pyplot()
    names = ["passive", *[n for n in metrics if n != "passive"]] if "passive" in metrics \
        else list(metrics)
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.8), sharey=False)
    for ax, key, (short, label, _i, _w) in zip(axes, RMS_KEYS, _AXES, strict=True):
        values = [metrics[n].get(key) or 0.0 for n in names]
        colours = [_colour(n, i) for i, n in enumerate(names)]
        bars = ax.bar(range(len(names)), values, color=colours)
        for bar, name in zip(bars, names, strict=True):
            if name.endswith("@ideal"):
                bar.set_hatch("//")
                bar.set_edgecolor("white")
        ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=7)
        ax.set_title(f"RMS {short}", fontsize=9)
        ax.set_ylabel(label.replace("acc.", "RMS acc."), fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"{scenario}: RMS body accelerations (hatched: ideal actuators)", fontsize=10)
    fig.set_layout_engine("constrained")
    path = out_dir / (filename or f"{_file_part(scenario)}_rms.png")
    return save_figure(fig, path)


def plot_reductions(metrics: Mapping[str, Mapping[str, Any]], scenario: str, out_dir: Path,
                    keys: Sequence[str] | None = None) -> Path:
    """Bar chart of the % change of each controller against passive.

    Peaks on a bump, RMS on a random road (:func:`headline_keys`) unless ``keys`` is given.
    """
    plt = _pyplot()
    keys = tuple(keys or headline_keys(scenario))
    ref = metrics["passive"]
    names = [n for n in metrics if n != "passive"]
    fig, ax = plt.subplots(figsize=(9.5, 3.8))
    width = 0.8 / max(len(keys), 1)
    x = np.arange(len(names))
    shades = ("#0072B2", "#E69F00", "#009E73")
    for j, key in enumerate(keys):
        values = [np.nan if (c := change_or_none(metrics[n].get(key), ref.get(key))) is None
                  else c for n in names]
        ax.bar(x + j * width, values, width, label=key, color=shades[j % 3])
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(x + width * (len(keys) - 1) / 2, names, rotation=20, fontsize=8)
    ax.set_ylabel("% change against passive")
    kind = "RMS" if keys[0].startswith("rms") else "peak"
    ax.set_title(f"{scenario}: {kind} change against passive (negative is better)")
    ax.grid(axis="y", alpha=0.3)
    fig.legend(loc="outside right center", fontsize=8, frameon=False)
    fig.set_layout_engine("constrained")
    path = out_dir / f"{_file_part(scenario)}_reductions.png"
    return save_figure(fig, path)


def plot_scenario(runs: Mapping[str, Any], scenario: str, out_dir: Path) -> list[Path]:
    """Every figure of one scenario of a comparison (the report links them all).

    A bump: body accelerations through the EH actuators and, separately, with ideal
    actuators (dashed).  A random road: PSDs (EH and ideal) and RMS bars.  Both: the %
    change of the headline figures against passive.
    """
    metrics = {c: o.metrics for c, o in runs.items()}
    part = _file_part(scenario)
    paths: list[Path] = []
    eh, ideal = pick_controllers(list(runs)), pick_controllers(list(runs), ideal=True)
    if is_random_road(scenario):
        paths.append(plot_psd(runs, scenario, out_dir, controllers=eh))
        if ideal:
            paths.append(plot_psd(runs, scenario, out_dir, controllers=ideal,
                                  filename=f"{part}_psd_ideal.png"))
        paths.append(plot_rms_bars(metrics, scenario, out_dir))
    else:
        paths += plot_time_histories(runs, scenario, out_dir, controllers=eh,
                                     title=f"{scenario}: body accelerations, EH actuators")
        if ideal:
            paths += plot_time_histories(runs, scenario, out_dir, controllers=ideal,
                                         filename=f"{part}_body_acc_ideal.png",
                                         title=f"{scenario}: body accelerations, ideal "
                                               "actuators (dashed)")
    if "passive" in metrics and len(metrics) > 1:
        paths.append(plot_reductions(metrics, scenario, out_dir))
    return paths


# --------------------------------------------------------------------------- conclusions

PAPER_TABLE4: Mapping[str, Any] = {
    "passive_peaks": {"peak_heave_acc": 2.375, "peak_pitch_acc": 2.759,
                      "peak_roll_acc": 2.090},
    "rmpc_reduction_percent": {"peak_heave_acc": 32.5, "peak_pitch_acc": 31.8,
                               "peak_roll_acc": 45.4},
}
"""The paper's Table 4: passive peak body accelerations [m/s², rad/s², rad/s²] and the
reductions of its RMPC [%]."""


def _reductions(m: Mapping[str, Any], ref: Mapping[str, Any], keys: Sequence[str]
                ) -> list[float | None]:
    out: list[float | None] = []
    for k in keys:
        v, r = m.get(k), ref.get(k)
        out.append(None if v is None or r in (None, 0) else percent_change(v, r))
    return out


def _verdict_cell(changes: Sequence[float | None]) -> str:
    known = [c for c in changes if c is not None]
    if not known:
        return "—"
    better = sum(c < 0 for c in known)
    word = ("better" if better == len(known) else "worse" if better == 0 else "mixed")
    text = " / ".join("—" if c is None else f"{c:+.1f}" for c in changes)
    return f"{word}: {text} %"


def summary_block(metrics: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> str:
    """The conclusion of a comparison: per controller, the verdict against passive on each
    headline figure of each scenario and against the limits, and the sentences that follow
    from them.

    ``metrics`` is ``{scenario: {controller: metrics}}`` (with ``broken_limits`` from
    :func:`ehas.limits.mark_limits`).
    """
    scenarios = list(metrics)
    controllers = list(dict.fromkeys(c for runs in metrics.values() for c in runs))
    head = ["controller"]
    for s in scenarios:
        kind = "RMS" if is_random_road(s) else "peak"
        head.append(f"{s}: {kind} heave / pitch / roll vs passive")
    head.append("limits")
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    all_better, better_broken, worse = [], [], []
    for c in controllers:
        cells, broken, changes_all = [], [], []
        for s in scenarios:
            m = metrics[s].get(c)
            ref = metrics[s].get("passive", {})
            if m is None:
                cells.append("—")
                continue
            broken += [f"{b} ({s})" for b in _broken(m)]
            if c == "passive":
                cells.append(" / ".join(_fmt(k, m.get(k)) for k in headline_keys(s))
                             + " (reference)")
                continue
            ch = _reductions(m, ref, headline_keys(s))
            changes_all += [x for x in ch if x is not None]
            cells.append(_verdict_cell(ch))
        limits = "✗ " + ", ".join(broken) if broken else "ok"
        lines.append(f"| {c} | " + " | ".join(cells) + f" | {limits} |")
        if c == "passive":
            continue
        if changes_all and all(x < 0 for x in changes_all):
            (better_broken if broken else all_better).append((c, broken))
        elif changes_all:
            worse.append((c, broken))
    sentences = []
    if all_better:
        sentences.append("Better than passive on every headline figure and within every "
                         "limit: " + ", ".join(f"`{c}`" for c, _ in all_better) + ".")
    else:
        sentences.append("No controller is better than passive on every headline figure "
                         "while keeping every limit.")
    if better_broken:
        sentences.append("Better than passive on every headline figure but breaking a "
                         "limit: " + "; ".join(f"`{c}` ({', '.join(b)})"
                                               for c, b in better_broken) + ".")
    if worse:
        sentences.append("Worse than passive on at least one headline figure: "
                         + ", ".join(f"`{c}`" + (" (also breaks a limit)" if b else "")
                                     for c, b in worse) + ".")
    for s in scenarios:
        ref = metrics[s].get("passive")
        if not ref:
            continue
        best = []
        for k in headline_keys(s):
            cands = [(change, c) for c, m in metrics[s].items() if c != "passive"
                     and (change := change_or_none(m.get(k), ref.get(k))) is not None]
            if cands:
                value, c = min(cands)
                best.append(f"{k.split('_')[1]} `{c}` {value:+.1f} %")
        if best:
            sentences.append(f"Largest changes on {s}: " + ", ".join(best) + ".")
    return "\n".join(["## Summary", "", " ".join(sentences), "", *lines, "",
                      "Headline figures: peak body accelerations on a bump, RMS on a random "
                      "road; negative is a reduction against passive. Limits: see the "
                      "detailed tables below."])


def paper_block(metrics: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> str:
    """The paper's Table 4 beside ehas's figures (``bump-paper`` if run, else ``bump``)."""
    scenario = "bump-paper" if "bump-paper" in metrics else "bump"
    runs = metrics.get(scenario)
    if not runs or "passive" not in runs:
        return ""
    passive = runs["passive"]
    paper_p, paper_r = PAPER_TABLE4["passive_peaks"], PAPER_TABLE4["rmpc_reduction_percent"]
    lines = [f"## Paper vs ehas (Table 4, scenario `{scenario}`)", "",
             "| figure | heave | pitch | roll |", "|---|---|---|---|",
             "| passive peak, paper [m/s², rad/s², rad/s²] | "
             + " | ".join(f"{paper_p[k]:.3f}" for k in PEAK_KEYS) + " |",
             "| passive peak, ehas | "
             + " | ".join(_fmt(k, passive.get(k)) for k in PEAK_KEYS) + " |",
             "| RMPC reduction, paper | "
             + " | ".join(f"{paper_r[k]:.1f} %" for k in PEAK_KEYS) + " |"]
    for name in ("rmpc", "rmpc@ideal"):
        if name in runs:
            red = _reductions(runs[name], passive, PEAK_KEYS)
            lines.append(f"| `{name}` reduction, ehas | "
                         + " | ".join("—" if r is None else f"{-r:.1f} %" for r in red) + " |")
    if scenario == "bump":
        lines += ["", "The `bump` scenario is the paper's road test as specified, not fitted "
                  "to Table 4's passive peaks (the scenario `bump-paper` is), so its passive "
                  "peaks differ from the paper's."]
    return "\n".join(lines)


def _figures_block(figures: Sequence[Path], base: Path) -> str:
    if not figures:
        return ""
    lines = ["## Figures", ""]
    for f in figures:
        rel = Path(f).relative_to(base) if Path(f).is_relative_to(base) else Path(f).name
        lines += [f"- [{rel}]({rel})", "", f"  ![{rel}]({rel})", ""]
    return "\n".join(lines).rstrip()


# --------------------------------------------------------------------------- HTML

_CSS = ("body{font-family:system-ui,sans-serif;max-width:72rem;margin:2rem auto;padding:0 1rem;"
        "color:#222}table{border-collapse:collapse;margin:1rem 0;font-size:.85rem}"
        "td,th{border:1px solid #ccc;padding:.25rem .5rem;text-align:left}"
        "th{background:#f3f3f3}img{max-width:100%;display:block;margin:.5rem 0}"
        "code{background:#f3f3f3;padding:0 .2rem}")


def _inline(text: str, base: Path | None, embed: bool) -> str:
    import base64
    import html
    import re

    out = html.escape(text, quote=False)

    def image(match: re.Match[str]) -> str:
        alt, src = match.group(1), match.group(2)
        target = (base / src) if base is not None else Path(src)
        if embed and target.exists():
            data = base64.b64encode(target.read_bytes()).decode("ascii")
            src = f"data:image/png;base64,{data}"
        return f'<img alt="{alt}" src="{src}">'

    out = re.sub(r"!\[([^\]]*)\]\(([^)]+)\)", image, out)
    out = re.sub(r"\[([^\]]+)\]\(([^)]+)\)", r'<a href="\2">\1</a>', out)
    out = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return out


def markdown_to_html(text: str, *, title: str, base: Path | None = None,
                     embed: bool = True) -> str:
    """HTML of the Markdown ehas writes (headings, paragraphs, lists, tables, images).

    With ``embed``, every image found under ``base`` is embedded as a base64 data URI, so
    the page is one self-contained file.
    """
    import html as _html

    body: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{_inline(line[level:].strip(), base, embed)}</h{level}>")
            i += 1
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
                i += 1
            rows = [r for r in rows if not all(set(c) <= set("-: ") for c in r)]
            table = ["<table>"]
            for n, r in enumerate(rows):
                tag = "th" if n == 0 else "td"
                table.append("<tr>" + "".join(f"<{tag}>{_inline(c, base, embed)}</{tag}>"
                                               for c in r) + "</tr>")
            body.append("\n".join(table + ["</table>"]))
        elif line.lstrip().startswith("- "):
            items = []
            while i < len(lines) and (lines[i].lstrip().startswith("- ")
                                      or lines[i].startswith("  ") or not lines[i].strip()):
                if lines[i].strip():
                    content = lines[i].strip()
                    content = content[2:] if content.startswith("- ") else content
                    if lines[i].lstrip().startswith("- "):
                        items.append(_inline(content, base, embed))
                    elif items:
                        items[-1] += " " + _inline(content, base, embed)
                i += 1
            body.append("<ul>" + "".join(f"<li>{it}</li>" for it in items) + "</ul>")
        else:
            para = []
            while i < len(lines) and lines[i].strip() and not lines[i].startswith(("#", "|")):
                para.append(lines[i].strip())
                i += 1
            body.append(f"<p>{_inline(' '.join(para), base, embed)}</p>")
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{_html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")


def write_html(path: str | Path, markdown: str, *, title: str) -> Path:
    """Write ``markdown`` as one self-contained HTML file (images embedded)."""
    path = Path(path)
    return write_text(path, markdown_to_html(markdown, title=title, base=path.parent))


def fault_table(scenario: str, fault: str, record: Mapping[str, Any]) -> str:
    """Markdown table of one fault on one scenario: each controller's headline figures and
    largest stroke with the % change against its own fault-free run, and its limits
    (``record``: :func:`ehas.studies.fault_record`)."""
    keys = (*headline_keys(scenario), "max_stroke")
    lines = [f"### {scenario} under `{fault}`: {record.get('description', '')}", "",
             "| controller | " + " | ".join(f"{k} [{_UNITS[k]}]" for k in keys)
             + " | limits |", "|---" * (len(keys) + 2) + "|"]
    for name, m in record.get("controllers", {}).items():
        if "diverged" in m:
            lines.append(f"| {name} | " + " | ".join("—" for _ in keys)
                         + f" | ✗ diverged: {m['diverged'][:120]} |")
            continue
        change = m.get("degradation_pct", {})
        cells = []
        for k in keys:
            pct = change.get(k)
            cells.append(_fmt(k, m.get(k)) + ("" if pct is None else f" ({pct:+.1f} %)"))
        broken = _broken(m)
        lines.append(f"| {name} | " + " | ".join(cells) + " | "
                     + (("✗ " + ", ".join(broken)) if broken else "ok") + " |")
    skipped = record.get("not_applicable", {})
    if skipped:
        lines.append("")
        lines.append("Not applicable: " + "; ".join(f"{n} ({why})" for n, why in skipped.items()))
    return "\n".join(lines)


def faults_block(faults: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> str:
    """The ``## Faults`` section: :func:`fault_table` per scenario and fault ("" for
    none)."""
    tables = [fault_table(s, f, rec) for s, by_fault in faults.items()
              for f, rec in by_fault.items()]
    if not tables:
        return ""
    head = ("## Faults\n\nEach controller under each single fault (docs/howto/faults.md); "
            "in brackets the change against the same controller's fault-free run on the same "
            "road; ✗: a broken limit, or a run that diverged.")
    return "\n\n".join([head, *tables])


def write_compare_report(out_dir: Path, metrics: Mapping[str, Mapping[str, Mapping[str, Any]]],
                         *, intro: str, figures: Sequence[Path] = (),
                         extras: Mapping[str, Mapping[str, Mapping[str, float]]] | None = None,
                         title: str = "ehas compare",
                         faults: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None
                         ) -> str:
    """Write ``report.md`` and ``report.html`` of a comparison; return the text of the
    summary and the tables (what ``ehas compare`` prints).

    Order: the summary (verdicts against passive and the limits), the paper's Table 4 beside
    ehas's, then per scenario the headline and detailed tables (broken limits marked), the
    faulted runs (``faults``: ``{scenario: {fault: record}}``, :func:`faults_block`), then
    every figure, linked and shown.
    """
    extras = extras or {}
    tables = []
    for scenario, runs in metrics.items():
        tables.append(peak_table(scenario, runs))
        tables.append(detail_table(scenario, runs, extras.get(scenario)))
    blocks = [summary_block(metrics), paper_block(metrics), "## Detailed tables",
              *tables, faults_block(faults or {}), _figures_block(figures, out_dir)]
    blocks = [b for b in blocks if b]
    write_report(out_dir / "report.md", title, [intro, *blocks])
    write_html(out_dir / "report.html", f"# {title}\n\n" + "\n\n".join([intro, *blocks]),
               title=title)
    return "\n\n".join(b for b in blocks if not b.startswith("## Figures"))


def write_report(path: str | Path, title: str, sections: Sequence[str]) -> Path:
    """Write a Markdown report: a title and its sections."""
    return write_text(path, f"# {title}\n\n" + "\n\n".join(sections) + "\n")
