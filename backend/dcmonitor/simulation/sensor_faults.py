"""Faults of the current channel, injected into samples (what the plausibility checks catch).

``inject(t, va, ia, fault)`` returns copies of ``va`` (V) and ``ia`` (A) with one
fault of the current measurement from ``fault.start_s`` to ``fault.end_s`` (s, on the
samples' clock ``t``):

- ``frozen``: the channel repeats one value bit for bit (the last sample before the
  fault, or ``value_a``, e.g. 0 A);
- ``flat_top``: it saturates at ``+-level_a`` (default: ``level_fraction`` of the
  largest ``|ia|`` in the second before the fault), below any configured clip;
- ``sign_swap``: it reads ``-ia`` (reversed wiring or a sign error in the gateway);
- ``dropout``: it reads zero, with ``noise_a`` of noise (the front end still
  digitises its noise), while the voltage goes on; with ``voltage_v`` the voltage
  is also held there (e.g. 220 V on a drive at standstill), with ``voltage_noise_v``.

Deterministic for a given ``seed``. Times s, voltages V, currents A.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
FaultKind = Literal["frozen", "flat_top", "sign_swap", "dropout"]
KINDS: tuple[FaultKind, ...] = ("frozen", "flat_top", "sign_swap", "dropout")


@dataclass(frozen=True)
class SensorFault:
    """One fault of the current channel over ``[start_s, end_s)`` (see the module doc)."""

    kind: FaultKind
    start_s: float
    end_s: float = math.inf
    value_a: float | None = None  # frozen: the value held (None: the last sample before)
    level_a: float | None = None  # flat_top: the saturation level (None: from level_fraction)
    level_fraction: float = 0.7  # flat_top: of the largest |ia| in the second before
    noise_a: float = 0.05  # dropout: noise of the zero reading, A (standard deviation)
    voltage_v: float | None = None  # dropout: the voltage held too (None: it goes on)
    voltage_noise_v: float = 0.5  # dropout with voltage_v: its noise, V
    seed: int = 0


def inject(
    t: FloatArray, va: FloatArray, ia: FloatArray, fault: SensorFault
) -> tuple[FloatArray, FloatArray]:
    """``(va, ia)`` with ``fault`` injected (copies; the inputs are unchanged).

    Examples
    --------
    >>> t = np.arange(1, 6) * 1e-3
    >>> _, ia = inject(t, np.full(5, 100.0), np.arange(5.0), SensorFault("frozen", 0.003))
    >>> ia.tolist()
    [0.0, 1.0, 1.0, 1.0, 1.0]
    """
    va = np.array(va, dtype=np.float64)
    ia = np.array(ia, dtype=np.float64)
    k0, k1 = np.searchsorted(t, [fault.start_s, fault.end_s], side="left")
    if k1 <= k0:
        return va, ia
    window = slice(int(k0), int(k1))
    n = int(k1 - k0)
    rng = np.random.default_rng(fault.seed)
    if fault.kind == "frozen":
        value = fault.value_a
        if value is None:
            value = float(ia[k0 - 1]) if k0 > 0 else 0.0
        ia[window] = value
    elif fault.kind == "flat_top":
        level = fault.level_a
        if level is None:
            before = np.abs(ia[np.searchsorted(t, fault.start_s - 1.0) : k0])
            level = fault.level_fraction * (float(before.max()) if before.size else 0.0)
        ia[window] = np.clip(ia[window], -level, level)
    elif fault.kind == "sign_swap":
        ia[window] = -ia[window]
    elif fault.kind == "dropout":
        ia[window] = rng.normal(0.0, fault.noise_a, n) if fault.noise_a > 0 else 0.0
        if fault.voltage_v is not None:
            noise = rng.normal(0.0, fault.voltage_noise_v, n) if fault.voltage_noise_v > 0 else 0.0
            va[window] = fault.voltage_v + noise
    else:
        raise ValueError(f"kind: unknown fault {fault.kind!r} (known: {', '.join(KINDS)})")
    return va, ia
