"""Typed exceptions of ehas.

Every layer may import this module; it imports nothing of ours.  A message names the
quantity, the value received and what is allowed.
"""

__all__ = ["EhasError", "ParameterError", "DesignError", "SimulationError", "CodegenError"]


class EhasError(Exception):
    """Base class of every ehas error."""


class ParameterError(EhasError, ValueError):
    """A parameter, configuration value or input file is invalid."""


class DesignError(EhasError):
    """A controller cannot be designed as asked (not control-affine, singular G, ...)."""


class SimulationError(EhasError):
    """A closed-loop simulation produced a NaN or ran away."""


class CodegenError(EhasError):
    """Export, compilation or verification of generated C code failed."""
