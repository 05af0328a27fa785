"""Named simulation scenarios for ``dcmonitor simulate``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Scenario:
    description: str
    plant: dict[str, Any] = field(default_factory=dict)


SCENARIOS: dict[str, Scenario] = {
    "ripple-heating": Scenario(
        "the paper's full load (107 V mean, 60 V 100 Hz ripple, ~7.75 A at ~86 rad/s cold) "
        "from rest and ambient, smooth-ripple plant (continuous conduction)",
        {"vdc_v": 107.0, "ripple_v": 60.0},
    ),
}
