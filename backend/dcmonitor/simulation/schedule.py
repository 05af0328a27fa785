"""Piecewise-constant scenario schedules: what the operator and the load do over time."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dcmonitor.simulation import drive as dk


@dataclass(frozen=True)
class Segment:
    """From ``start_s`` on: the drive's command and its load.

    ``speed_ref_rad_s`` is the speed reference (ramped by the controller);
    the load torque is ``load_nm_s_per_rad * omega + load_nm`` (the constant
    part is reactive, like friction); ``enabled=False`` stops firing (the
    drive coasts); ``alpha_deg`` fixes the firing angle open loop.
    """

    start_s: float
    speed_ref_rad_s: float = 0.0
    load_nm_s_per_rad: float = 0.0
    load_nm: float = 0.0
    enabled: bool = True
    alpha_deg: float | None = None


def schedule_array(segments: list[Segment]) -> NDArray[np.float64]:
    """Pack segments (sorted by start, the first at 0 s) into the kernel's table."""
    if not segments or segments[0].start_s != 0.0:
        raise ValueError("segments: the first segment must start at 0 s")
    starts = [s.start_s for s in segments]
    if any(b <= a for a, b in zip(starts, starts[1:], strict=False)):
        raise ValueError("segments: start times must increase")
    table = np.empty((len(segments), dk.N_SCHED))
    for row, s in zip(table, segments, strict=True):
        row[dk.S_T] = s.start_s
        row[dk.S_WREF] = s.speed_ref_rad_s
        row[dk.S_VISC] = s.load_nm_s_per_rad
        row[dk.S_CONST] = s.load_nm
        row[dk.S_ON] = 1.0 if s.enabled else 0.0
        row[dk.S_ALPHA] = math.nan if s.alpha_deg is None else s.alpha_deg
    return table
