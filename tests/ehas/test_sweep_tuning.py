"""The rmpc family's tuning knobs change the design's weights as documented.

Expectation independent of :func:`ehas.sweep.tuning.design_for`: the shipped design's own
output weights (``paper_design().output_weights``), each multiplied by the knob that names
its output; the law's Q (what the closed-form gain is computed from) must carry them.
"""

from __future__ import annotations

import numpy as np
import pytest

from ehas.design.fullcar.rmpc_paper import paper_design
from ehas.errors import ParameterError
from ehas.models.params import load_preset
from ehas.sweep.tuning import TUNING_RANGES, design_for

PARAMS = load_preset("alleyne-hedrick")
DT = 1e-3


def _q(controller) -> np.ndarray:  # noqa: ANN001
    return np.diag(np.asarray(controller.rmpc.law.Q))


def test_q_roll_scales_the_roll_entry_of_q_only() -> None:
    shipped = paper_design()
    names, weights = shipped.outputs, np.array(shipped.output_weights)
    ctrl = design_for("rmpc-nominal", PARAMS, DT, {"q_roll": 3.0, "q_deflection": 2.0})
    expected = np.array([w * (3.0 if n == "roll_acc" else 2.0 if n.startswith("deflection")
                              else 1.0) for n, w in zip(names, weights, strict=True)])
    # the weights are products of two floats: equal to a few ulp
    np.testing.assert_allclose(_q(ctrl), expected, rtol=1e-15, atol=0)
    assert names.index("roll_acc") == 2
    # the design's other settings are the shipped ones
    assert ctrl.design.horizon == shipped.horizon
    assert ctrl.design.input_weight == shipped.input_weight


def _rate(controller, index: int) -> np.ndarray:  # noqa: ANN001
    """The law's force rate [N/s] at rest but for 0.1 in body state ``index``."""
    law = controller.rmpc.law
    x = np.zeros(law.n_x)
    x[index] = 0.1
    return np.array(law.law(x, np.zeros(law.n_w), np.zeros(law.n_p))).ravel()


def test_q_roll_changes_the_roll_response_only() -> None:
    assert TUNING_RANGES["rmpc"]["q_roll"] == (0.1, 10.0)
    laws = [design_for("rmpc-nominal", PARAMS, DT, {"q_roll": f}) for f in (0.25, 1.0, 4.0)]
    np.testing.assert_array_equal(_q(laws[1]), np.array(paper_design().output_weights))
    # state order [z, θ, φ, z_u1..4, ż, θ̇, φ̇, ...]: a roll rate (index 9) asks for a roll
    # moment rate U1 - U2 + U3 - U4 that grows with the roll weight
    moment = [_rate(c, 9) @ np.array([1.0, -1.0, 1.0, -1.0]) for c in laws]
    assert 0 < moment[0] < moment[1] < moment[2]
    # the car is left-right symmetric, so a heave rate (index 7) excites no roll and its
    # answer does not depend on the roll weight (1e-9: rounding of the weighted solve)
    for c in (laws[0], laws[2]):
        np.testing.assert_allclose(_rate(c, 7), _rate(laws[1], 7), rtol=1e-9)
    with pytest.raises(ParameterError, match="q_rol"):
        design_for("rmpc", PARAMS, DT, {"q_rol": 2.0})
