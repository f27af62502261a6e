"""Whether one run keeps the limits of the design checks, and which it breaks.

The limits are those of the ``constraints.*`` rows of ``ehas check``: both read them through
:func:`constraint_results` here, with the values of :class:`ehas.config.CheckSettings`, from a
run's metrics:

``stroke``
    ``max_stroke`` ≤ 0.08 m;
``tyre_load``
    on a bump (``bump``, ``bump-paper``) the largest tyre unloading
    ``max_tyre_unload_ratio`` ≤ 1.1 × the passive car's on the same road (below 1 when the
    passive figure is not given); on a random road the largest per-corner RMS dynamic tyre
    load ``rms_tyre_load_ratio`` ≤ 1/3 of the static load;
``force``
    ``max_actuator_force`` ≤ A_p P_s;
``pressure_margin``
    ``min_pressure_margin`` > 0 (EH actuators only: the load pressure stays inside the
    supply pressure);
``pressure_clip``
    ``clip_count`` = 0 (the physical clip of the load pressure never acted).

A limit whose metric does not apply to the run (the pressure margin of an ideal actuator)
is not broken.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, MutableMapping
from dataclasses import dataclass

from ehas.config import CheckSettings
from ehas.design.lyapunov import CheckResult
from ehas.models.params import SuspensionParams

__all__ = ["LimitVerdict", "LIMIT_NAMES", "check_limits", "constraint_results",
           "describe_broken", "mark_limits"]

LIMIT_NAMES: tuple[str, ...] = ("stroke", "tyre_load", "force", "pressure_margin",
                                "pressure_clip")
"""Names of the limits, in the order they are checked."""


@dataclass(frozen=True)
class LimitVerdict:
    """The limits of one run."""

    limits_ok: bool
    """True when no limit is broken."""
    broken_limits: tuple[str, ...]
    """Names (:data:`LIMIT_NAMES`) of the broken limits."""
    details: Mapping[str, str]
    """Per broken limit: the figure against its limit, in words."""


def constraint_results(metrics: Mapping[str, float | None], params: SuspensionParams,
                       scenario: str, settings: CheckSettings,
                       passive: Mapping[str, float | None] | None = None,
                       zero_demand: Mapping[str, float | None] | None = None
                       ) -> list[CheckResult]:
    """The four constraint checks of one run from its metrics (docs/conventions.md names).

    Road holding: on the bump the unloading ratio ``max_tyre_unload_ratio`` may exceed the
    passive car's (``passive``, its metrics) by ``bump_tyre_factor`` at most (without
    ``passive``: below 1); on a random road ``rms_tyre_load_ratio`` ≤ ``tyre_rms_limit``.
    ``zero_demand`` (the metrics of the same actuators commanded zero force) adds that
    run's figure to each detail, which tells a limit the actuators break by themselves from
    one the law breaks.
    """
    fmax = params.hydraulics.max_force
    if scenario.startswith("bump"):  # bump and bump-paper
        tyre_key, tyre_limit, tyre_rel = "max_tyre_unload_ratio", 1.0, "<"
        if passive is not None and passive.get("max_tyre_unload_ratio") is not None:
            tyre_limit = settings.bump_tyre_factor * float(passive["max_tyre_unload_ratio"])
            tyre_rel = "<="
    else:
        tyre_key, tyre_limit, tyre_rel = "rms_tyre_load_ratio", settings.tyre_rms_limit, "<="
    rows = [
        ("stroke", "max_stroke", settings.stroke_limit, "<=", "m"),
        ("tyre_load", tyre_key, tyre_limit, tyre_rel, "-"),
        ("force", "max_actuator_force", fmax, "<=", "N"),
        ("pressure_margin", "min_pressure_margin", 0.0, ">", "Pa"),
    ]
    out = []
    for label, key, limit, rel, unit in rows:
        value = metrics.get(key)
        name = f"constraints.{scenario}.{label}"
        if value is None or not math.isfinite(float(value)):
            out.append(CheckResult(name, False, "n/a", f"{rel} {limit:g} {unit}",
                                   f"{key} not available for this run"))
            continue
        v = float(value)
        ok = {"<=": v <= limit, "<": v < limit, ">": v > limit}[rel]
        detail = f"{key} = {v:.4g} {unit}"
        if label == "tyre_load" and key != "max_tyre_unload_ratio" \
                and metrics.get("max_tyre_unload_ratio") is not None:
            detail += f"; largest unloading {float(metrics['max_tyre_unload_ratio']):.4g}"
        if zero_demand is not None and zero_demand.get(key) is not None:
            detail += (f"; the actuators with zero force demand: "
                       f"{float(zero_demand[key]):.4g} {unit}")
        out.append(CheckResult(name, bool(ok), v, f"{rel} {limit:.4g} {unit}", detail))
    return out


def _scenario_kind(scenario: str) -> str:
    return "bump" if scenario.startswith("bump") else scenario


def check_limits(metrics: Mapping[str, float | None], params: SuspensionParams,
                 scenario: str, passive: Mapping[str, float | None] | None = None,
                 settings: CheckSettings | None = None) -> LimitVerdict:
    """Check a run's metrics against the limits.

    Parameters
    ----------
    metrics : mapping
        The run's metrics (the names of ``results.json``, SI units), as from
        :func:`ehas.studies.run_one`.
    params : SuspensionParams
        The parameters of the run (A_p P_s gives the force limit).
    scenario : str
        The scenario name: a name starting with ``bump`` uses the bump's road-holding limit.
    passive : mapping, optional
        The passive car's metrics on the same road (the bump's road-holding reference).
    settings : CheckSettings, optional
        The limit values (default those of ``ehas check``).

    Returns
    -------
    LimitVerdict
    """
    st = settings or CheckSettings()
    kind = _scenario_kind(scenario)
    details: dict[str, str] = {}
    for row in constraint_results(metrics, params, kind, st, passive):
        label = row.name.rsplit(".", 1)[-1]
        if isinstance(row.figure, str):  # metric not available: the limit does not apply
            continue
        if not row.passed:
            details[label] = f"{row.detail} (limit {row.limit})"
    clips = metrics.get("clip_count")
    if clips is not None and math.isfinite(float(clips)) and float(clips) > 0:
        details["pressure_clip"] = f"clip_count = {int(clips)} (limit 0)"
    broken = tuple(n for n in LIMIT_NAMES if n in details)
    return LimitVerdict(not broken, broken, {n: details[n] for n in broken})


def describe_broken(controller: str, scenario: str, verdict: LimitVerdict) -> str:
    """One warning line naming the broken limits of a run ("" when none is broken)."""
    if verdict.limits_ok:
        return ""
    return (f"ehas: warning: {controller} on {scenario} breaks "
            f"{len(verdict.broken_limits)} limit(s): "
            + "; ".join(f"{n}: {verdict.details[n]}" for n in verdict.broken_limits))


def mark_limits(runs: Mapping[str, Mapping[str, object]], params: SuspensionParams,
                settings: CheckSettings | None = None) -> None:
    """Add ``limits_ok`` and ``broken_limits`` to the metrics of every run.

    ``runs`` is ``{scenario: {controller: outcome}}`` where each outcome has a ``metrics``
    dict (:class:`ehas.studies.RunOutcome`); the bump's road-holding limit uses the
    scenario's ``passive`` run when there is one.  The metrics dicts are updated in place.
    """
    for scenario, by_controller in runs.items():
        passive = by_controller.get("passive")
        reference = getattr(passive, "metrics", None)
        for outcome in by_controller.values():
            metrics: MutableMapping[str, object] = outcome.metrics  # type: ignore[attr-defined]
            verdict = check_limits(metrics, params, scenario, reference,  # type: ignore[arg-type]
                                   settings)
            metrics["limits_ok"] = verdict.limits_ok
            metrics["broken_limits"] = list(verdict.broken_limits)
