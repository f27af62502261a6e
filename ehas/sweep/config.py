"""Configuration of ``ehas montecarlo`` and ``ehas pareto``.

The TOML file of :func:`ehas.studies.load_study_config` (parameter tables and ``[study]``)
with two optional tables::

    [sweep]                      # ehas montecarlo
    samples = 64                 # parameter samples
    method = "sobol"             # or "lhs"
    seed = 0                     # seed of the sampler
    road_seeds = [0]             # random-road seeds crossed with the samples
    controllers = ["passive", "skyhook", "lqr", "rmpc"]
    scenarios = ["bump"]
    [sweep.ranges]               # relative deviations [low, high]; replaces the default box
    sprung_mass = [-0.3, 0.3]

    [pareto]                     # ehas pareto
    points = 32                  # tuning points per family
    seed = 0
    scenario = "bump"
    [pareto.ranges.rmpc]         # knob = [low, high] (sampled geometrically)
    horizon = [0.5, 10.0]

Unless ``[study]`` sets ``compile``:

- ``ehas montecarlo`` runs the closed loop as native code (``"auto"``: the VM only where no
  C compiler exists).  The plant's parameters are a runtime input of the compiled loop and
  every design is made once on the nominal car, so each design compiles once (per cache
  folder) and every sampled car reuses it.
- ``ehas pareto`` runs on the CasADi virtual machine: every tuning point is a new law, so
  native code would be compiled anew for every task (1.5 to 2.5 s each here), where the VM
  costs about 0.2 s more per simulated second.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehas.config import check_seed
from ehas.errors import ParameterError
from ehas.studies import (
    StudyConfig,
    check_scenario,
    parse_controller,
    read_config,
    study_config_from_mapping,
)
from ehas.sweep.space import ParameterBox
from ehas.sweep.tuning import TUNING_RANGES, family_of
from ehas.validation import integer_in_range

__all__ = ["SweepSettings", "ParetoSettings", "load_sweep_config", "DEFAULT_COMPILE",
           "MAX_SWEEP_SIZE"]

MAX_SWEEP_SIZE = 100_000
"""Largest number of parameter samples (``--samples``) or tuning points per family
(``--points``): each is one closed-loop run per controller (and road seed), so 1e5 is
already days of work on a workstation; a larger count is refused before any task (it
would exhaust memory while the tasks are listed)."""


def _names(value: Any, key: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, list | tuple) or not value:
        raise ParameterError(f"{key} = {value!r}; allowed: a non-empty list of names")
    return tuple(value)


@dataclass(frozen=True)
class SweepSettings:
    """The Monte Carlo design: box, samples, seeds, controllers and scenarios."""

    box: ParameterBox = field(default_factory=ParameterBox)
    """Parameter box and sampler."""
    samples: int = 64
    """Parameter samples (each crossed with every road seed and controller)."""
    road_seeds: tuple[int, ...] = (0,)
    """Random-road seeds (the bump has one road; its tasks use the first seed only)."""
    controllers: tuple[str, ...] = ("passive", "skyhook", "lqr", "rmpc")
    """Controllers; ``passive`` is always added, as the reference of the bump tyre limit."""
    scenarios: tuple[str, ...] = ("bump",)
    """Scenarios."""

    def __post_init__(self) -> None:
        integer_in_range("sweep", "samples", self.samples, 1, MAX_SWEEP_SIZE)
        for i, seed in enumerate(self.road_seeds):
            check_seed(seed, f"sweep.road_seeds[{i}]")
        if not self.road_seeds:
            raise ParameterError("sweep.road_seeds is empty; allowed: at least one seed")
        for name in self.controllers:
            parse_controller(name)
        for name in self.scenarios:
            check_scenario(name)

    def replace(self, **changes: Any) -> SweepSettings:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class ParetoSettings:
    """The tuning sweep: points per family, sampler seed, scenario and knob ranges."""

    points: int = 32
    """Tuning points per family (plus the shipped default)."""
    seed: int = 0
    """Seed of the Sobol sampler of the tuning box."""
    scenario: str = "bump"
    """Scenario: comfort is the heave peak on the bump, ISO 2631 a_wz on a random road."""
    ranges: Mapping[str, Mapping[str, tuple[float, float]]] = field(
        default_factory=lambda: {k: dict(v) for k, v in TUNING_RANGES.items()})
    """Family -> knob -> (low, high), > 0."""

    def __post_init__(self) -> None:
        integer_in_range("pareto", "points", self.points, 1, MAX_SWEEP_SIZE)
        check_scenario(self.scenario)
        for family, knobs in self.ranges.items():
            if family not in TUNING_RANGES:
                raise ParameterError(f"pareto.ranges: unknown family {family!r}; allowed: "
                                     f"{', '.join(TUNING_RANGES)}")
            for knob, pair in knobs.items():
                if knob not in TUNING_RANGES[family]:
                    raise ParameterError(f"pareto.ranges.{family}: unknown knob {knob!r}; "
                                         f"allowed: {', '.join(TUNING_RANGES[family])}")
                low, high = (float(x) for x in pair)
                if not 0 < low <= high < float("inf"):
                    raise ParameterError(f"pareto.ranges.{family}.{knob} = {pair!r}; "
                                         "allowed: 0 < low <= high")

    def knobs(self, controller: str) -> Mapping[str, tuple[float, float]]:
        """The knob ranges of a controller's family (empty for passive)."""
        return self.ranges.get(family_of(controller), {})

    def replace(self, **changes: Any) -> ParetoSettings:
        return dataclasses.replace(self, **changes)


DEFAULT_COMPILE: Mapping[str, str] = {"montecarlo": "auto", "pareto": "vm"}
"""``study.compile`` of each command when the file's ``[study]`` does not set it (module
docstring)."""


def load_sweep_config(path: str | Path | None, *, command: str = "montecarlo"
                      ) -> tuple[StudyConfig, SweepSettings, ParetoSettings]:
    """Read the study, sweep and Pareto settings of a configuration file (or defaults).

    ``command`` (``"montecarlo"`` or ``"pareto"``) picks the default of ``study.compile``
    (:data:`DEFAULT_COMPILE`).
    """
    if command not in DEFAULT_COMPILE:
        raise ParameterError(f"load_sweep_config: command = {command!r}; allowed: "
                             f"{', '.join(DEFAULT_COMPILE)}")
    data: dict[str, Any] = {} if path is None else dict(read_config(path))
    source = "defaults" if path is None else Path(path).name
    sweep = dict(data.pop("sweep", {}))
    pareto = dict(data.pop("pareto", {}))
    study_table = data.get("study", {})
    study = study_config_from_mapping(data, source=source)
    if "compile" not in study_table:
        study = study.replace(compile=DEFAULT_COMPILE[command])
    box_keys = {"method", "seed", "ranges"}
    box_args = {k: sweep.pop(k) for k in list(sweep) if k in box_keys}
    allowed = {f.name for f in dataclasses.fields(SweepSettings)} - {"box"}
    for key in sweep:
        if key not in allowed | box_keys:
            raise ParameterError(f"{source}: unknown key sweep.{key}; allowed: "
                                 f"{sorted(allowed | box_keys)}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in sweep.items()}
    for key in ("controllers", "scenarios"):
        if key in sweep:
            values[key] = _names(sweep[key], f"sweep.{key}")
    settings = SweepSettings(box=ParameterBox(**box_args), **values)
    p_allowed = {f.name for f in dataclasses.fields(ParetoSettings)}
    for key in pareto:
        if key not in p_allowed:
            raise ParameterError(f"{source}: unknown key pareto.{key}; allowed: "
                                 f"{sorted(p_allowed)}")
    if "ranges" in pareto:
        merged = {k: dict(v) for k, v in TUNING_RANGES.items()}
        for family, knobs in dict(pareto["ranges"]).items():
            merged.setdefault(family, {}).update(dict(knobs))
        pareto["ranges"] = merged
    return study, settings, ParetoSettings(**pareto)
