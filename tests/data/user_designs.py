"""A user's own designs, as a user would write them outside ehas (used by the tests).

The tests put this folder on ``sys.path`` (``PYTHONPATH`` for the command line) and name the
builders as ``user_designs:lqr_block`` in TOML files and on the command line.

* :func:`lqr_block` returns a CasADi force-law block ``U = -K x_b`` with the gain K of the
  built-in LQR: through the same force loop it must reproduce the built-in ``lqr`` runs.
* :func:`zero_command_block` returns a Python controller block that commands nothing: on
  the ideal plant that is the passive car.
* :func:`not_a_controller` returns a number, which ehas must refuse.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ehas.design.fullcar.baselines import LQR, TUNED_LQR_WEIGHTS
from ehas.solvers.block import CasadiBlock, PythonBlock, Signal

BODY_UNITS = ("m", "rad", "rad", "m", "m", "m", "m",
              "m/s", "rad/s", "rad/s", "m/s", "m/s", "m/s", "m/s")


def lqr_block(config, plant) -> CasadiBlock:
    """The built-in LQR's gain as a force-law block ``(body_state, road) -> force``."""
    gain = LQR(config.params, TUNED_LQR_WEIGHTS, sample_time=config.control_dt).gain
    x = ca.SX.sym("x", 0)
    xb = ca.SX.sym("body_state", 14)
    q = ca.SX.sym("road", 4)
    step = ca.Function("user_lqr", [x, xb, q], [x, -ca.mtimes(ca.DM(gain), xb)],
                       ["x", "body_state", "road"], ["x_next", "force"])
    return CasadiBlock(step, [Signal("body_state", 14, "mixed", units=BODY_UNITS),
                              Signal("road", 4, "m")],
                       [Signal("force", 4, "N")], sample_time=config.control_dt,
                       name="user-lqr")


def zero_command_block(config, plant) -> PythonBlock:
    """A Python controller ``(plant_state, road) -> command`` that always commands 0."""

    def step(x, plant_state, road):
        return x, np.zeros(4)

    return PythonBlock("zero-command", config.control_dt,
                       [Signal("plant_state", plant.n_states, "SI"), Signal("road", 4, "m")],
                       [Signal("command", 4, "N")], step=step)


def not_a_controller(config, plant) -> float:
    """Not a controller at all."""
    return 42.0
