"""The one explicit protocol of a controller design: an object that gives its block.

A controller is a :class:`~ehas.solvers.block.Block`.  A *design* (the full-car baselines
Passive, Skyhook and LQR, the force-level and spool-level RMPC) is an object with a
``name``, a ``sample_time`` [s] and a ``block()`` method that returns that block: a force
law ``(body_state, road) -> force`` or a controller ``(plant_state, road) -> command``.
The workbench accepts a Block or a :class:`ControllerDesign`, decided by ``isinstance``
against this runtime-checkable protocol, nothing else.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ehas.solvers.block import Block

__all__ = ["ControllerDesign"]


@runtime_checkable
class ControllerDesign(Protocol):
    """A designed controller that gives its block.

    Attributes
    ----------
    name : str
        The controller's name (the block's name).
    sample_time : float
        Controller period [s].
    """

    name: str
    sample_time: float

    def block(self) -> Block:
        """The controller's block: a force law ``(body_state, road) -> force`` [N] or a
        controller ``(plant_state, road) -> command``."""
        ...
