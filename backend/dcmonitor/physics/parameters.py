"""Motor parameters of the Acarnley & Al-Tayie model (model.md §2-§3).

Symbols follow the paper; every field states its SI unit. The defaults are the
paper's 3 kW motor; ``J`` and ``b`` are not in the paper and are chosen so that
``J/b = 4.6 s`` (its mechanical time constant) and ``kt * 7.75 A = b * 86 rad/s``
(its full-load operating point).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field


class MotorParameters(BaseModel):
    """Electrical, mechanical and thermal parameters of one brushed DC motor.

    Invalid values raise ``pydantic.ValidationError`` (a ``ValueError``) whose
    message names the offending field.

    Examples
    --------
    >>> p = MotorParameters()
    >>> p.Ra0
    3.43
    >>> MotorParameters.from_json(p.to_json()) == p
    True
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    Ra0: float = Field(3.43, gt=0, le=1e3, description="armature resistance at ambient, ohm")
    La: float = Field(0.034, gt=0, le=10, description="armature inductance, H")
    ke: float = Field(0.9348, gt=0, le=100, description="EMF constant, V*s/rad")
    kt: float = Field(0.9348, gt=0, le=100, description="torque constant, N*m/A")
    alpha: float = Field(
        0.004, ge=0, le=0.05, description="temperature coefficient of resistance, 1/K"
    )
    k0: float = Field(4.33, gt=0, le=1e6, description="heat transfer to ambient at rest, W/K")
    kT: float = Field(
        0.0028, ge=0, le=1, description="increase of heat transfer with speed (fan), s/rad"
    )
    k_ir: float = Field(0.0041, ge=0, le=1e3, description="iron-loss constant, W/(rad/s)^2")
    H: float = Field(18000.0, gt=0, le=1e9, description="armature thermal capacity, J/K")
    J: float = Field(0.387, gt=0, le=1e6, description="total inertia, kg*m^2")
    b: float = Field(
        0.0842,
        ge=0,
        le=1e4,
        description="viscous friction (incl. speed-proportional load), N*m*s/rad",
    )
    reference_temperature_c: float = Field(
        20.0, ge=-60, le=100, description="winding temperature at which Ra0 was measured, degC"
    )

    @classmethod
    def from_json(cls, text: str | bytes) -> MotorParameters:
        """Parse and validate parameters from a JSON object (missing fields take defaults)."""
        return cls.model_validate_json(text)

    def to_json(self) -> str:
        """Serialise to an indented JSON object with every field."""
        return self.model_dump_json(indent=2)

    def at_ambient(self, ambient_c: float) -> MotorParameters:
        """The same motor with ``Ra0``/``alpha`` restated for another ambient, degC.

        The model's temperature is a rise above ambient and ``Ra0`` the resistance
        at ambient; copper follows ``R = R_ref (1 + alpha (T - T_ref))``, so with
        ``g = 1 + alpha (ambient - T_ref)`` the exact restatement is
        ``Ra0' = Ra0 g`` and ``alpha' = alpha / g``.
        """
        g = 1.0 + self.alpha * (ambient_c - self.reference_temperature_c)
        if not (math.isfinite(g) and g > 0.0):
            raise ValueError(f"ambient_c: {ambient_c} degC is outside the copper model")
        return self.model_copy(
            update={
                "Ra0": self.Ra0 * g,
                "alpha": self.alpha / g,
                "reference_temperature_c": ambient_c,
            }
        )

    def resistance_ohm(self, theta_k: float) -> float:
        """Armature resistance at a temperature rise ``theta_k`` (K above ambient), ohm."""
        return self.Ra0 * (1.0 + self.alpha * theta_k)
