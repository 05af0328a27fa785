"""Physics of the brushed DC motor: parameters, model, thermal limits, observability.

Pure functions and value objects only: nothing in this package does I/O.
"""

from dcmonitor.physics.model import jacobian, model_rhs
from dcmonitor.physics.parameters import MotorParameters

__all__ = ["MotorParameters", "jacobian", "model_rhs"]
