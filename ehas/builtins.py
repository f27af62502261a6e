"""The built-in controller and scenario builders of ehas.

:mod:`ehas.registry` registers each of them under its name, exactly as a user registers
their own (see ``docs/howto/own-controller.md``).

A **controller builder** is called as ``builder(config, plant)`` with the study's
:class:`~ehas.config.StudyConfig` and the :class:`~ehas.models.plant.Plant` the controller
will drive, and returns either a force law (a controller with ``force_law()``, run on the
plant through the force loop) or a controller for the plant itself (see
:func:`ehas.studies.build_controller`).

A **scenario builder** is called as ``builder(params, speed_kmh=..., duration=..., seed=...,
dt=...)`` and returns the :class:`~ehas.models.road.RoadProfile` at the four wheels.

The RMPC builders go through :func:`ehas.design_cache.rmpc_controller`, so a design is
derived once per process and parameter set.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from ehas.design.fullcar.baselines import (
    LQR,
    TUNED_LQR_WEIGHTS,
    TUNED_SKYHOOK_GAIN,
    Passive,
    Skyhook,
)
from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.force_loop import PIForceLoop
from ehas.design.fullcar.mpc import QPMPCController
from ehas.design.fullcar.rmpc import RMPCController
from ehas.design.fullcar.rmpc_paper import PaperRMPCController
from ehas.design_cache import rmpc_controller
from ehas.models.params import SuspensionParams
from ehas.models.plant import Plant
from ehas.models.road import (
    ISO8608_CLASSES,
    RoadProfile,
    bump_road,
    iso8608_road,
    paper_bump_road,
)

if TYPE_CHECKING:  # the type only: ehas.config imports the registry, which imports this
    from ehas.config import StudyConfig

__all__ = ["BUILTIN_CONTROLLERS", "BUILTIN_SCENARIOS", "build_passive", "build_skyhook",
           "build_lqr", "build_rmpc", "build_rmpc_nominal", "build_qp_mpc",
           "build_qp_mpc_preview", "bump_scenario", "bump_paper_scenario", "iso_scenario"]


def build_passive(config: StudyConfig, plant: Plant) -> Passive:
    """``passive``: zero force demand (on the ideal plant: the car on its springs alone)."""
    return Passive()


def build_skyhook(config: StudyConfig, plant: Plant) -> Skyhook:
    """``skyhook``: the skyhook baseline, gain tuned by the RMPC's criterion
    (:data:`~ehas.design.fullcar.baselines.TUNED_SKYHOOK_GAIN`)."""
    return Skyhook(config.params, gain=TUNED_SKYHOOK_GAIN)


def build_lqr(config: StudyConfig, plant: Plant) -> LQR:
    """``lqr``: the discrete LQR baseline at the controller tick, weights tuned by the
    RMPC's criterion (:data:`~ehas.design.fullcar.baselines.TUNED_LQR_WEIGHTS`)."""
    return LQR(config.params, TUNED_LQR_WEIGHTS, sample_time=config.control_dt)


def build_rmpc(config: StudyConfig, plant: Plant) -> RMPCController | PaperRMPCController:
    """``rmpc``: the closed-form RMPC with the FLS and robust terms (default design: the
    force-rate design on the paper's outputs)."""
    return rmpc_controller(config.params, robust=True, sample_time=config.control_dt)


def build_rmpc_nominal(config: StudyConfig, plant: Plant
                       ) -> RMPCController | PaperRMPCController:
    """``rmpc-nominal``: the same law without the FLS and robust terms."""
    return rmpc_controller(config.params, robust=False, sample_time=config.control_dt)


def _qp_mpc(config: StudyConfig, plant: Plant, preview: bool) -> QPMPCController:
    """The QP-MPC controller block on ``plant`` (on EH, with the study's force loop)."""
    feedback = None
    if plant.kind != "ideal":
        feedback = (PIForceLoop(plant.params.hydraulics) if config.force_loop == "pi"
                    else default_force_fopid(plant.params, dt=config.control_dt))
    return QPMPCController(plant.params, plant, preview=preview, feedback=feedback,
                           control_dt=config.control_dt)


def build_qp_mpc(config: StudyConfig, plant: Plant) -> QPMPCController:
    """``qp-mpc``: the constrained QP-MPC (DAQP, actuator-aware; a Python block)."""
    return _qp_mpc(config, plant, preview=False)


def build_qp_mpc_preview(config: StudyConfig, plant: Plant) -> QPMPCController:
    """``qp-mpc-preview``: the QP-MPC with preview of the rear track."""
    return _qp_mpc(config, plant, preview=True)


def bump_scenario(params: SuspensionParams, *, speed_kmh: float, duration: float,
                  seed: int = 0, dt: float = 1e-4) -> RoadProfile:
    """``bump``: one triangular bump per track (the paper's road test)."""
    return bump_road(speed_kmh / 3.6, duration, dt, params.vehicle.wheelbase)


def bump_paper_scenario(params: SuspensionParams, *, speed_kmh: float, duration: float,
                        seed: int = 0, dt: float = 1e-4) -> RoadProfile:
    """``bump-paper``: the two-track bump fitted to the paper's Table 4 passive peaks
    (:data:`~ehas.models.road.PAPER_BUMP`)."""
    return paper_bump_road(speed_kmh / 3.6, duration, dt, params.vehicle.wheelbase)


def iso_scenario(road_class: str) -> Callable[..., RoadProfile]:
    """The builder of ``iso-<road_class>``: a random ISO 8608 road of that class."""

    def build(params: SuspensionParams, *, speed_kmh: float, duration: float,
              seed: int = 0, dt: float = 1e-4) -> RoadProfile:
        return iso8608_road(road_class, speed_kmh / 3.6, duration, dt,
                            params.vehicle.wheelbase, seed=seed)

    build.__name__ = build.__qualname__ = f"iso_{road_class}_scenario"
    build.__doc__ = f"``iso-{road_class}``: a random road of ISO 8608 class {road_class}."
    return build


BUILTIN_CONTROLLERS: dict[str, Callable[[StudyConfig, Plant], object]] = {
    "passive": build_passive,
    "skyhook": build_skyhook,
    "lqr": build_lqr,
    "rmpc": build_rmpc,
    "rmpc-nominal": build_rmpc_nominal,
    "qp-mpc": build_qp_mpc,
    "qp-mpc-preview": build_qp_mpc_preview,
}
"""The built-in controller names and their builders, in the order of the tables."""

BUILTIN_SCENARIOS: dict[str, Callable[..., RoadProfile]] = {
    "bump": bump_scenario, "bump-paper": bump_paper_scenario,
    **{f"iso-{c}": iso_scenario(c) for c in ISO8608_CLASSES}}
"""The built-in scenario names and their builders."""
