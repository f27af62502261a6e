"""One task of a sweep (one closed-loop run) and its key.

This is the one place where the sweep meets :mod:`ehas.studies`.  :func:`simulate_task`
builds the whole controller (the outer design and, for EH actuators, its force loop) on
the **nominal** parameters, once per process and design, then reuses it: the controller
does not know the car it drives.  It builds the car as built from the task's deviations
(:func:`~ehas.sweep.space.apply_deviations`) and runs the nominal controller on it through
:func:`ehas.studies.run_one`; the run starts at that car's own static equilibrium.

Compiled once: the closed loop of one controller design (its law and the plant's
equations), since the plant's parameters are a runtime input of the compiled code
(:mod:`ehas.solvers.integrate`).  Varies per task: the parameter vector of the car as
built, its initial state and the road.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ehas.errors import EhasError, SimulationError
from ehas.models.plant import Plant
from ehas.studies import RunOutcome, StudyConfig, build_controller, run_one
from ehas.sweep.resume import code_version
from ehas.sweep.space import apply_deviations
from ehas.sweep.tuning import design_for

__all__ = ["Task", "run_task", "simulate_task", "code_version", "WALL_CLOCK_METRICS"]

WALL_CLOCK_METRICS: tuple[str, ...] = ("control_step_time_median",)
"""Metrics measured with a wall clock; left out of the records, which must be identical
between a serial and a distributed run."""


def _canonical(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items())}
    if isinstance(value, tuple | list):
        return [_canonical(v) for v in value]
    if isinstance(value, float):
        return float.hex(value)  # exact, so two keys differ iff the numbers differ
    return value


@functools.lru_cache(maxsize=16)
def _canonical_study(study: StudyConfig) -> Any:
    # every task of a sweep shares its study: canonical once, not once per key (~0.5 ms)
    return _canonical(study.replace(processes=1))


@dataclass(frozen=True)
class Task:
    """One closed-loop run of a sweep.

    Attributes
    ----------
    controller, scenario : str
        Names as in :mod:`ehas.studies`.
    road_seed : int
        Seed of the random road (unused by the bump, still part of the key).
    sample : int
        Index of the parameter sample (or tuning point) in its sweep.
    deviations : tuple of (name, deviation)
        Relative parameter deviations of the car as built (:mod:`ehas.sweep.space`).
    tuning : tuple of (knob, value)
        Tuning of the design (:mod:`ehas.sweep.tuning`); empty: the shipped default.
    study : StudyConfig
        The nominal study: parameters the design is made on, speeds, durations, steps.
    """

    controller: str
    scenario: str
    road_seed: int
    sample: int
    deviations: tuple[tuple[str, float], ...]
    tuning: tuple[tuple[str, float], ...]
    study: StudyConfig

    @functools.cached_property
    def key(self) -> str:
        """SHA-256 (24 hex digits) of design, parameters, road, seed and code version."""
        spec = _canonical({"controller": self.controller, "scenario": self.scenario,
                           "road_seed": self.road_seed, "deviations": dict(self.deviations),
                           "tuning": dict(self.tuning), "code": code_version()})
        spec["study"] = _canonical_study(self.study)  # the same text as canonical in place
        text = json.dumps(spec, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:24]

    def describe(self) -> dict[str, Any]:
        """The task's columns of its record."""
        out: dict[str, Any] = {"key": self.key, "controller": self.controller,
                               "scenario": self.scenario, "road_seed": self.road_seed,
                               "sample": self.sample,
                               "tuning": json.dumps(dict(self.tuning), sort_keys=True),
                               "code_version": code_version()}
        out.update({f"d_{name}": float(d) for name, d in self.deviations})
        return out


@functools.lru_cache(maxsize=64)
def _controller(controller: str, study: StudyConfig, tuning: tuple[tuple[str, float], ...]
                ) -> tuple[Any, str]:
    # a controller depends on (controller, nominal study, tuning) only: each worker process
    # builds it once, on the nominal car, and reuses it for every parameter sample and road
    # seed (so its compiled loop is one library for all of them)
    outer = design_for(controller, study.params, study.control_dt, dict(tuning))
    block, plant = build_controller(controller, study, outer=outer)
    return block, plant.kind


def simulate_task(task: Task) -> RunOutcome:
    """Run one task: the nominal controller on the car as built (module docstring).

    Raises what :func:`ehas.studies.run_one` raises (a :class:`~ehas.errors.SimulationError`
    for a diverging run, another :class:`~ehas.errors.EhasError` for a design that cannot be
    made or a car out of range).
    """
    block, kind = _controller(task.controller, task.study, task.tuning)
    params = apply_deviations(task.study.params, dict(task.deviations))
    config = task.study.replace(params=params, seed=task.road_seed, processes=1)
    return run_one(block, task.scenario, config, plant=Plant(params, kind),
                   label=task.controller)


def run_task(task: Task) -> dict[str, Any]:
    """Run one task; return its record (the task's columns, status, error, metrics).

    A run that stops with :class:`~ehas.errors.SimulationError` (a diverging design or
    car), or a design that cannot be made (another :class:`~ehas.errors.EhasError`), gives
    ``status = "failed"`` with the error's type and text; metrics are then absent.
    """
    record = task.describe()
    try:
        outcome = simulate_task(task)
    except SimulationError as exc:
        record.update(status="failed", error=f"SimulationError: {exc}")
        return record
    except EhasError as exc:
        record.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        return record
    record.update(status="done", error="")
    for name, value in outcome.metrics.items():
        if name in WALL_CLOCK_METRICS:
            continue
        v = None if value is None else float(value)
        record[name] = None if v is None or not math.isfinite(v) else v
    return record
