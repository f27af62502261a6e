"""Tables, figures, Markdown and JSON reports of comparison studies.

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
           "plot_time_histories", "plot_reductions", "run_meta", "plots_enabled",
           "format_metrics", "save_figure", "clean_json", "change_or_none"]

PEAK_KEYS = ("peak_heave_acc", "peak_pitch_acc", "peak_roll_acc")
DETAIL_KEYS = ("rms_heave_acc", "iso2631_awz", "max_stroke", "max_tyre_load_ratio",
               "max_tyre_unload_ratio", "rms_tyre_load_ratio", "max_actuator_force",
               "min_pressure_margin",
               "control_step_time_median")
_UNITS = {"peak_heave_acc": "m/s²", "peak_pitch_acc": "rad/s²", "peak_roll_acc": "rad/s²",
          "rms_heave_acc": "m/s²", "rms_pitch_acc": "rad/s²", "rms_roll_acc": "rad/s²",
          "iso2631_awz": "m/s²", "max_stroke": "m", "max_tyre_load_ratio": "-",
          "max_tyre_unload_ratio": "-", "rms_tyre_load_ratio": "-",
          "max_actuator_force": "N", "min_pressure_margin": "MPa",
          "control_step_time_median": "µs"}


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


def save_figure(fig: Any, path: Path, *, option: str = "--out") -> Path:
    """Save a matplotlib figure as PNG through a temporary file and an atomic rename."""
    return atomic_write(path, lambda handle: fig.savefig(handle, format="png", dpi=110),
                        option=option)


def change_or_none(value: Any, reference: Any) -> float | None:
    """The % change against ``reference``, or None where it is undefined (a metric that
    does not apply, or a zero reference: e.g. passive on a road that never excites it)."""
    if value is None or reference is None or reference == 0:
        return None
    return percent_change(value, reference)


def _fmt(key: str, value: Any) -> str:
    if value is None:
        return "—"
    if key == "min_pressure_margin":
        return f"{value / 1e6:.2f}"
    if key == "control_step_time_median":
        return f"{value * 1e6:.1f}"
    if key == "max_actuator_force":
        return f"{value:.0f}"
    return f"{value:.4g}"


def _change(value: Any, reference: Any) -> str:
    if value is None or reference is None or reference == 0:
        return ""
    return f" ({percent_change(value, reference):+.1f} %)"


def peak_table(scenario: str, metrics: Mapping[str, Mapping[str, Any]]) -> str:
    """Table-4-style Markdown table: peak accelerations with % change against passive."""
    ref = metrics.get("passive", {})
    head = ("| controller | " + " | ".join(f"{k} [{_UNITS[k]}]" for k in PEAK_KEYS) + " |")
    lines = [f"### {scenario}: peak body accelerations", "", head,
             "|---" * (len(PEAK_KEYS) + 1) + "|"]
    for name, m in metrics.items():
        cells = [_fmt(k, m.get(k)) + ("" if name == "passive" else _change(m.get(k), ref.get(k)))
                 for k in PEAK_KEYS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def detail_table(scenario: str, metrics: Mapping[str, Mapping[str, Any]],
                 extra: Mapping[str, Mapping[str, float]] | None = None) -> str:
    """RMS, weighted RMS, limits used and step time per controller."""
    head = "| controller | " + " | ".join(f"{k} [{_UNITS[k]}]" for k in DETAIL_KEYS) + " |"
    lines = [f"### {scenario}: ride, limits and cost", "", head,
             "|---" * (len(DETAIL_KEYS) + 1) + "|"]
    ref = metrics.get("passive", {})
    for name, m in metrics.items():
        cells = []
        for k in DETAIL_KEYS:
            cell = _fmt(k, m.get(k))
            if k == "rms_heave_acc" and name != "passive":
                cell += _change(m.get(k), ref.get(k))
            cells.append(cell)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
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


def plot_time_histories(results: Mapping[str, Any], scenario: str, out_dir: Path,
                        reference: str = "passive", *, option: str = "--out") -> list[Path]:
    """Figs. 3–5 style: heave, pitch and roll acceleration, passive against each active."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [("heave acceleration [m/s²]", 0, "heave"), ("pitch acceleration [rad/s²]", 1,
                                                         "pitch"),
              ("roll acceleration [rad/s²]", 2, "roll")]
    paths = []
    ref = results.get(reference)
    for label, idx, short in labels:
        fig, ax = plt.subplots(figsize=(8, 3.6))
        if ref is not None:
            ax.plot(ref.result.time, ref.result.signals["body_acc"][:, idx], "k-", lw=1.4,
                    label=reference)
        for name, outcome in results.items():
            if name == reference:
                continue
            ax.plot(outcome.result.time, outcome.result.signals["body_acc"][:, idx], lw=0.9,
                    label=name)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.set_title(f"{scenario}: {short} acceleration")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
        fig.tight_layout()
        path = out_dir / f"{scenario}_{short}_acc.png"
        try:
            save_figure(fig, path, option=option)
        finally:
            plt.close(fig)
        paths.append(path)
    return paths


def plot_reductions(metrics: Mapping[str, Mapping[str, Any]], scenario: str, out_dir: Path,
                    keys: Sequence[str] = PEAK_KEYS, *, option: str = "--out") -> Path:
    """Bar chart of the % change of each controller against passive; a change that is
    undefined (metric not applicable, or passive's value is 0) is left out and marked
    ``n/a`` under its group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref = metrics["passive"]
    names = [n for n in metrics if n != "passive"]
    fig, ax = plt.subplots(figsize=(9, 3.8))
    width = 0.8 / max(len(keys), 1)
    x = np.arange(len(names))
    for j, key in enumerate(keys):
        changes = [change_or_none(metrics[n].get(key), ref.get(key)) for n in names]
        values = [np.nan if c is None else c for c in changes]
        ax.bar(x + j * width, values, width, label=key)
        for i, c in enumerate(changes):
            if c is None:
                ax.text(x[i] + j * width, 0.0, "n/a", ha="center", va="bottom", fontsize=6)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(x + width * (len(keys) - 1) / 2, names, rotation=20, fontsize=8)
    ax.set_ylabel("% change against passive")
    ax.set_title(f"{scenario}: change against passive (negative is better)")
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = out_dir / f"{scenario}_reductions.png"
    try:
        save_figure(fig, path, option=option)
    finally:
        plt.close(fig)
    return path


def write_report(path: str | Path, title: str, sections: Sequence[str], *,
                 option: str = "--out") -> Path:
    """Write a Markdown report through a temporary file and an atomic rename."""
    return write_text(path, f"# {title}\n\n" + "\n\n".join(sections) + "\n", option=option)
