"""Recorded runs of an independent drive simulator, read in place (never copied here).

The runs come from a thyristor-drive simulator that shares no code or equations with
dcmonitor: a single-phase bridge on 280 V rms with its own speed and current loops, the
paper's motor, a two-node thermal truth (winding and core; the resistance follows the
winding), iron losses, front-end noise and a 12-bit integrating ADC whose clock is locked
to the 50 Hz mains. Its folder holds, per run, ``<stem>.samples.xz`` (little-endian int16
ADC codes, ``va`` and ``ia`` interleaved, 1 kHz, each the mean over the millisecond before
its time stamp ``k`` ms; sample 0 is instantaneous) and ``<stem>.truth.csv`` (one row a
second: ``t`` s at the second's middle, ``omega_rad_s``, ``theta_winding_k``,
``theta_core_k``, ``ia_mean_a``, ``ambient_c``), and ``index.json``.

The folder is ``$DCMONITOR_VALIDATION_DIR``, by default ``../shared/validation`` beside
the repository. A missing folder is an error that says where it was looked for.
"""

from __future__ import annotations

import json
import lzma
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

ROOT = Path(__file__).resolve().parents[2]
ENV = "DCMONITOR_VALIDATION_DIR"
DEFAULT_DIR = ROOT.parent / "shared" / "validation"
#: ADC scales: volts and amperes per code (+-400 V and +-25 A over 12 bits).
VOLTS_PER_CODE = 800.0 / 4096.0
AMPS_PER_CODE = 50.0 / 4096.0
SAMPLE_INTERVAL_S = 1e-3
AMBIENT_C = 20.0


class ValidationDataMissing(FileNotFoundError):
    """The validation folder (or a run in it) is not where it was looked for."""


@dataclass(frozen=True)
class Truth:
    """The simulator's truth, one row a second (means over the second, at its middle)."""

    t_s: FloatArray
    omega_rad_s: FloatArray
    theta_winding_k: FloatArray  # rise above ambient, K: what estimates are scored against
    theta_core_k: FloatArray
    ia_mean_a: FloatArray


@dataclass(frozen=True)
class ValidationRun:
    """One run: the samples as a gateway sends them (interval means) and the truth."""

    name: str
    choke_mh: float
    t_s: FloatArray  # end of each sample's interval, s (from the first interval mean on)
    va_v: FloatArray
    ia_a: FloatArray
    truth: Truth


def folder() -> Path:
    """The validation folder: ``$DCMONITOR_VALIDATION_DIR`` or the default beside the repo."""
    path = Path(os.environ.get(ENV, str(DEFAULT_DIR)))
    if not (path / "index.json").is_file():
        raise ValidationDataMissing(
            f"validation runs not found: {path / 'index.json'} does not exist "
            f"(set {ENV} to the folder of the independent simulator's runs)"
        )
    return path


def index() -> list[dict[str, object]]:
    """The runs ``index.json`` lists (name, samples, choke_mh, minutes)."""
    entries: list[dict[str, object]] = json.loads((folder() / "index.json").read_text())
    return entries


def names() -> list[str]:
    return [str(e["name"]) for e in index()]


def load(name: str, duration_s: float | None = None) -> ValidationRun:
    """Read run ``name`` in place; ``duration_s`` keeps only its first seconds.

    Sample 0 is an instantaneous reading, not an interval mean: it is left out, so the
    samples start with the mean over the first millisecond, stamped 1 ms.
    """
    base = folder()
    entry = next((e for e in index() if e["name"] == name), None)
    if entry is None:
        raise ValidationDataMissing(f"validation run {name!r} is not in {base / 'index.json'}")
    raw = lzma.decompress((base / f"{name}.samples.xz").read_bytes())
    codes = np.frombuffer(raw, "<i2").reshape(-1, 2)
    n = codes.shape[0]
    if duration_s is not None:
        n = min(n, int(round(duration_s / SAMPLE_INTERVAL_S)) + 1)
    va = codes[1:n, 0] * VOLTS_PER_CODE  # a float scale first: code * 800 overflows int16
    ia = codes[1:n, 1] * AMPS_PER_CODE
    t = np.arange(1, n) * SAMPLE_INTERVAL_S
    rows = np.genfromtxt(base / f"{name}.truth.csv", delimiter=",", names=True)
    if duration_s is not None:
        rows = rows[rows["t"] <= duration_s]
    truth = Truth(
        np.asarray(rows["t"], np.float64),
        np.asarray(rows["omega_rad_s"], np.float64),
        np.asarray(rows["theta_winding_k"], np.float64),
        np.asarray(rows["theta_core_k"], np.float64),
        np.asarray(rows["ia_mean_a"], np.float64),
    )
    return ValidationRun(name, float(entry.get("choke_mh", 0.0)), t, va, ia, truth)  # type: ignore[arg-type]
