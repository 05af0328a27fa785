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
    drive coasts; a chopper turns all its switches off, the current decays
    through the diodes into the DC link); ``alpha_deg`` fixes the bridge's
    firing angle open loop, ``duty`` the chopper's modulation index (-1..1,
    mean armature voltage about ``duty * Vdc``) open loop.
    """

    start_s: float
    speed_ref_rad_s: float = 0.0
    load_nm_s_per_rad: float = 0.0
    load_nm: float = 0.0
    enabled: bool = True
    alpha_deg: float | None = None
    duty: float | None = None


def schedule_array(segments: list[Segment]) -> NDArray[np.float64]:
    """Pack segments (sorted by start, the first at 0 s) into the kernel's table."""
    if not segments or segments[0].start_s != 0.0:
        raise ValueError("segments: the first segment must start at 0 s")
    starts = [s.start_s for s in segments]
    if any(b <= a for a, b in zip(starts, starts[1:], strict=False)):
        raise ValueError("segments: start times must increase")
    for s in segments:
        if s.duty is not None and not -1.0 <= s.duty <= 1.0:
            raise ValueError(f"duty: must be within -1..1 ({s.duty} from {s.start_s} s)")
    table = np.empty((len(segments), dk.N_SCHED))
    for row, s in zip(table, segments, strict=True):
        row[dk.S_T] = s.start_s
        row[dk.S_WREF] = s.speed_ref_rad_s
        row[dk.S_VISC] = s.load_nm_s_per_rad
        row[dk.S_CONST] = s.load_nm
        row[dk.S_ON] = 1.0 if s.enabled else 0.0
        row[dk.S_ALPHA] = math.nan if s.alpha_deg is None else s.alpha_deg
        row[dk.S_DUTY] = math.nan if s.duty is None else s.duty
    return table
