"""What each drive's OPC UA object holds: its variables, their units and how each is read
off an estimate (``Estimate.model_dump()``). Pure: no asyncua in here.

The variable names are the REST estimate's field names, units included, so that a
value means the same wherever it is read. Engineering units are UNECE codes
(OPC UA Part 8, EUInformation), as SCADA packages expect.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

#: The namespace of the drives' nodes; their NodeIds are ``ns=<it>;s=drives/<id>[/<name>]``.
NAMESPACE_URI = "urn:dcmonitor:drives"
#: The UNECE recommendation 20 namespace of the unit codes (OPC UA Part 8, 5.6.3).
UNECE_URI = "http://www.opcfoundation.org/UA/units/un/cefact"
#: ``alarm_level``'s values, in order: 0 ok, 1 warning, 2 trip.
ALARM_LEVELS = ("ok", "warning", "trip")


@dataclass(frozen=True)
class Unit:
    """A UNECE unit: ``code`` (e.g. CEL), its symbol and name."""

    code: str
    symbol: str
    name: str

    @property
    def unit_id(self) -> int:
        """The code as OPC UA's EUInformation.UnitId packs it (Part 8, 5.6.3)."""
        n = 0
        for ch in self.code:
            n = (n << 8) | ord(ch)
        return n


DEG_C = Unit("CEL", "°C", "degree Celsius")
KELVIN = Unit("KEL", "K", "kelvin")
RAD_S = Unit("2A", "rad/s", "radian per second")
AMPERE = Unit("AMP", "A", "ampere")
SECOND = Unit("SEC", "s", "second")

Kind = Literal["double", "int32", "boolean"]


@dataclass(frozen=True)
class Quantity:
    """One variable of a drive: its browse name, what it means, its unit (None: a count or
    a flag) and how it is read off an estimate."""

    name: str
    description: str
    unit: Unit | None
    kind: Kind
    read: Callable[[dict[str, Any]], float | int | bool]


def _time_to_trip_s(est: dict[str, Any]) -> float:
    t = est["limits"]["time_to_limit_s"]
    return math.inf if t is None else float(t)


QUANTITIES: tuple[Quantity, ...] = (
    Quantity("temperature_c", "armature temperature, °C", DEG_C, "double",
             lambda e: float(e["temperature_c"])),
    Quantity("temperature_rise_k", "armature temperature above ambient, K", KELVIN, "double",
             lambda e: float(e["temperature_rise_k"])),
    Quantity("temperature_sd_k", "standard deviation of the temperature estimate, K", KELVIN,
             "double", lambda e: float(e["temperature_sd_k"])),
    Quantity("speed_rad_s", "shaft speed, rad/s", RAD_S, "double",
             lambda e: float(e["speed_rad_s"])),
    Quantity("current_rms_a", "RMS armature current over the last ~1 s, A", AMPERE, "double",
             lambda e: float(e["current_rms_a"])),
    Quantity("continuous_current_a", "thermal limit: current the armature carries for ever "
             "from its present temperature, A", AMPERE, "double",
             lambda e: float(e["limits"]["continuous_current_a"])),
    Quantity("short_time_current_600s_a", "thermal limit: current it carries for 600 s from "
             "its present temperature, A", AMPERE, "double",
             lambda e: float(e["limits"]["short_time_current_600s_a"])),
    Quantity("short_time_current_60s_a", "thermal limit: current it carries for 60 s from its "
             "present temperature, A", AMPERE, "double",
             lambda e: float(e["limits"]["short_time_current_60s_a"])),
    Quantity("time_to_trip_s", "time until the trip temperature at the present current, s "
             "(+Inf: never)", SECOND, "double", _time_to_trip_s),
    Quantity("alarm_level", "the drive's thermal alarm: 0 ok, 1 warning, 2 trip", None,
             "int32", lambda e: ALARM_LEVELS.index(e["alarm"])),
    Quantity("observable", "false: the temperature is a model prediction only (no current, "
             "or the samples are held as implausible)", None, "boolean",
             lambda e: bool(e["observable"])),
)  # fmt: skip


def values(estimate: dict[str, Any]) -> list[float | int | bool]:
    """Every quantity's value in an estimate, in :data:`QUANTITIES` order."""
    return [q.read(estimate) for q in QUANTITIES]
