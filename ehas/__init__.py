"""ehas: a workbench for electro-hydraulic active suspension control.

The public API is organised by layer (``ehas.models``, ``ehas.solvers``, ``ehas.design``
and this package); the most used names are also reachable from here, imported on first
use so that ``import ehas`` stays fast::

    import ehas
    p = ehas.load_preset("seed")
    plant = ehas.Plant(p, "eh")
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "load_preset": "ehas.models.params",
    "load_params": "ehas.models.params",
    "SuspensionParams": "ehas.models.params",
    "FullCar": "ehas.models.vehicle",
    "Plant": "ehas.models.plant",
    "bump_road": "ehas.models.road",
    "iso8608_road": "ehas.models.road",
    "load_road_csv": "ehas.models.road",
    "simulate": "ehas.solvers.integrate",
    "SimulationSettings": "ehas.solvers.integrate",
    "for_plant": "ehas.design.fullcar.force_loop",
    "Passive": "ehas.design.fullcar.baselines",
    "Skyhook": "ehas.design.fullcar.baselines",
    "LQR": "ehas.design.fullcar.baselines",
    "derive_rmpc": "ehas.design.rmpc",
    "chen_gains": "ehas.design.rmpc",
    "StudyConfig": "ehas.config",
    "load_config": "ehas.config",
    "run_one": "ehas.studies",
    "compare": "ehas.studies",
    "register_controller": "ehas.registry",
    "register_scenario": "ehas.registry",
    "run_checks": "ehas.checks",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'ehas' has no attribute {name!r}")
