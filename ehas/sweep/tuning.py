"""The tuning knobs of each controller family, and the design a tuning builds.

=================================  ===================================================
family                             knobs (default range, sampled on a log scale)
=================================  ===================================================
``skyhook``                        ``gain_factor``: c_sky over the critical gain
                                   2√(k m_s/4) (0.1 … 3)
``lqr``, ``qp-mpc``,               :class:`~ehas.design.fullcar.baselines.RideWeights`
``qp-mpc-preview``                 acceptable sizes ``stroke`` [m] (0.01 … 0.16),
                                   ``tyre_deflection`` [m] (0.005 … 0.05), ``force`` [N]
                                   (500 … 10 000); a larger size is a cheaper output;
                                   the other sizes stay the shipped ones
                                   (:data:`~ehas.design.fullcar.baselines.TUNED_LQR_WEIGHTS`,
                                   the QP-MPC's own weights)
``rmpc``, ``rmpc-nominal``         the shipped force-rate design on the paper's outputs
                                   (:func:`~ehas.design.fullcar.rmpc_paper.paper_design`):
                                   ``horizon`` T [s] (0.001 … 0.03; shipped 3.41 ms),
                                   ``q_deflection`` (factor on the four deflection
                                   entries of the shipped Q, 0.1 … 10), ``q_roll``
                                   (factor on the roll-acceleration entry of the
                                   shipped Q, 0.1 … 10), ``r_factor`` (factor on the
                                   shipped R, 0.1 … 10)
=================================  ===================================================

An empty tuning is the shipped controller, built by its registered name exactly as
``ehas compare`` builds it (so a Monte Carlo's ``rmpc`` and ``lqr`` are compare's).  Every
design is made on the nominal parameters of the study (the controller does not know the car
as built).  A controller of
another family (a registered or ``module:callable`` one) has no knobs here and no design of
its own: :mod:`ehas.sweep.task` builds it by its name, on the nominal car, too.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from typing import Any

from ehas.design.fullcar import baselines
from ehas.design.fullcar.force_fopid import default_force_fopid
from ehas.design.fullcar.mpc import MPC_RIDE_WEIGHTS, PREVIEW_RIDE_WEIGHTS, QPMPCController
from ehas.design.fullcar.rmpc_paper import paper_design, rmpc_controller
from ehas.errors import ParameterError
from ehas.models.params import SuspensionParams
from ehas.models.plant import Plant

__all__ = ["TUNING_RANGES", "family_of", "design_for"]

TUNING_RANGES: Mapping[str, Mapping[str, tuple[float, float]]] = {
    "skyhook": {"gain_factor": (0.1, 3.0)},
    "lqr": {"stroke": (0.01, 0.16), "tyre_deflection": (0.005, 0.05), "force": (500.0, 1e4)},
    "qp-mpc": {"stroke": (0.01, 0.16), "tyre_deflection": (0.005, 0.05),
               "force": (500.0, 1e4)},
    "rmpc": {"horizon": (1e-3, 3e-2), "q_deflection": (0.1, 10.0), "q_roll": (0.1, 10.0),
             "r_factor": (0.1, 10.0)},
}
"""Family -> knob -> (low, high), all > 0 (sampled geometrically)."""


def family_of(controller: str) -> str:
    """The tuning family of a controller name (``rmpc-nominal@ideal`` -> ``rmpc``)."""
    base = controller.partition("@")[0]
    if base.startswith("qp-mpc"):
        return "qp-mpc"
    if base.startswith("rmpc"):
        return "rmpc"
    return base


def _check_tuning(family: str, tuning: Mapping[str, float]) -> None:
    allowed = TUNING_RANGES.get(family, {})
    for key, value in tuning.items():
        if key not in allowed:
            raise ParameterError(f"tuning of {family}: unknown knob {key!r}; allowed: "
                                 f"{', '.join(allowed) or 'none'}")
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ParameterError(f"tuning of {family}: {key} = {value!r}; allowed: > 0")


def design_for(controller: str, params: SuspensionParams, control_dt: float,
               tuning: Mapping[str, float]) -> Any:
    """The outer design of ``controller`` with ``tuning`` on ``params``.

    Returns the object :func:`ehas.studies.build_controller` takes as ``outer``, or None:
    for passive, for an empty tuning (the registered, shipped controller) and for a family
    without knobs.
    """
    base = controller.partition("@")[0]
    family = family_of(controller)
    _check_tuning(family, tuning)
    if base == "passive" or family not in TUNING_RANGES or not tuning:
        return None
    if family == "skyhook":
        factor = tuning.get("gain_factor", None)
        gain = None if factor is None else factor * baselines.critical_skyhook(params)
        return baselines.Skyhook(params, gain)
    if family in ("lqr", "qp-mpc"):
        weights = dataclasses.replace(baselines.TUNED_LQR_WEIGHTS, **dict(tuning))
        if family == "lqr":
            return baselines.LQR(params, weights, sample_time=control_dt)
        # the shipped MPC weights with the knobs replaced, on the nominal plant it drives,
        # with the default FOPID force loop on EH
        preview = base.endswith("preview")
        weights = dataclasses.replace(PREVIEW_RIDE_WEIGHTS if preview else MPC_RIDE_WEIGHTS,
                                      **dict(tuning))
        plant = Plant(params, "ideal" if controller.partition("@")[2] == "ideal" else "eh")
        feedback = None if plant.kind == "ideal" else default_force_fopid(params, dt=control_dt)
        return QPMPCController(params, plant, preview=preview, feedback=feedback,
                               weights=weights, control_dt=control_dt)
    shipped = paper_design()
    q = list(shipped.output_weights or ())
    factors = {"roll_acc": tuning.get("q_roll", 1.0)}
    q = [w * (tuning.get("q_deflection", 1.0) if name.startswith("deflection")
              else factors.get(name, 1.0))
         for name, w in zip(shipped.outputs, q, strict=True)]
    design = dataclasses.replace(
        shipped, horizon=tuning.get("horizon", shipped.horizon), output_weights=tuple(q),
        input_weight=shipped.input_weight * tuning.get("r_factor", 1.0))
    with warnings.catch_warnings():  # lightly damped modes are reported by ehas check
        warnings.simplefilter("ignore")
        return rmpc_controller(params, robust=base == "rmpc", sample_time=control_dt,
                               design=design)
