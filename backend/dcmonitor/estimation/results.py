"""What the estimator returns: rows of estimates, and counts of samples it could not use."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dcmonitor.estimation import layout as kn

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Estimates:
    """Estimates at the recorded samples, as columns (all arrays of one length).

    State estimates are never NaN. ``innovation_a`` is NaN for a sample that had
    no correction (untrusted, or the first sample) and ``innovation_rms_a`` for
    an interval without any; ``observable_fraction`` is the share of the
    interval's samples corrected while ``|ia_hat|`` was above the threshold.
    """

    t_s: FloatArray
    ia_hat_a: FloatArray
    omega_rad_s: FloatArray
    theta_k: FloatArray
    load_torque_nm: FloatArray
    var_ia_a2: FloatArray
    var_omega_rad2_s2: FloatArray
    var_theta_k2: FloatArray
    innovation_a: FloatArray
    innovation_rms_a: FloatArray
    ia_rms_a: FloatArray
    omega_mean_rad_s: FloatArray
    observable_fraction: FloatArray
    n_samples: NDArray[np.int64]
    n_untrusted: NDArray[np.int64]
    ambient_c: float
    temperature_sd_k: FloatArray  # the filter's sd combined with the Ra0 uncertainty, K
    inductance_ratio: FloatArray  # La_configured / La estimated, 1 (1 with fewer than 5 states)
    var_inductance_ratio: FloatArray  # its variance, 1 (0 with fewer than 5 states)
    flagged_fraction: FloatArray  # share of the interval's samples flagged implausible, 1
    held_fraction: FloatArray  # share held as a prediction for data quality, 1
    nis_max: FloatArray  # largest window mean of the normalised innovation squared, 1
    stuck_max: FloatArray  # largest window fraction of stuck current samples, 1
    frozen_max_s: FloatArray  # longest run of bit-identical currents while va moved, s
    implausible_checks: NDArray[np.int64]  # REASON_* bits at the row (0: plausible)
    #: Mean normalised innovation squared (innovation^2 over the filter's own innovation
    #: variance) over the interval's corrections, 1: about 1 where the filter's noise
    #: settings describe the drive (NaN: no correction in the interval).
    nis_mean: FloatArray

    @classmethod
    def from_kernel(cls, out: FloatArray, ambient_c: float, ra0_var_k2: FloatArray) -> Estimates:
        """Columns of the kernel's output; ``ra0_var_k2`` is the Ra0 uncertainty's variance
        of the temperature per row, K^2 (added to the filter's for ``temperature_sd_k``)."""
        col = out.T.copy()  # one copy of every column; each field a row of it
        return cls(
            t_s=col[kn.OUT_T],
            ia_hat_a=col[kn.OUT_IA],
            omega_rad_s=col[kn.OUT_OMEGA],
            theta_k=col[kn.OUT_THETA],
            load_torque_nm=col[kn.OUT_TL],
            var_ia_a2=col[kn.OUT_VAR],
            var_omega_rad2_s2=col[kn.OUT_VAR + 1],
            var_theta_k2=col[kn.OUT_VAR + 2],
            innovation_a=col[kn.OUT_INNOV],
            innovation_rms_a=col[kn.OUT_INNOV_RMS],
            ia_rms_a=col[kn.OUT_IA_RMS],
            omega_mean_rad_s=col[kn.OUT_OMEGA_MEAN],
            observable_fraction=col[kn.OUT_OBSERVABLE],
            n_samples=col[kn.OUT_COUNT].astype(np.int64),
            n_untrusted=col[kn.OUT_UNTRUSTED].astype(np.int64),
            ambient_c=ambient_c,
            temperature_sd_k=np.sqrt(np.maximum(col[kn.OUT_VAR + 2], 0.0) + ra0_var_k2),
            inductance_ratio=col[kn.OUT_LAM],
            var_inductance_ratio=col[kn.OUT_VAR_LAM],
            flagged_fraction=col[kn.OUT_FLAGGED],
            held_fraction=col[kn.OUT_HELD],
            nis_max=col[kn.OUT_NIS_MAX],
            stuck_max=col[kn.OUT_STUCK_MAX],
            frozen_max_s=col[kn.OUT_FROZEN_MAX],
            implausible_checks=col[kn.OUT_REASON].astype(np.int64),
            nis_mean=col[kn.OUT_NIS_MEAN],
        )

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def temperature_c(self) -> FloatArray:
        """Absolute armature temperature, degC."""
        return self.ambient_c + self.theta_k

    @property
    def observable(self) -> NDArray[np.bool_]:
        """True where most samples of the interval had current (state observed, not predicted)."""
        return self.observable_fraction >= 0.5


@dataclass
class Counters:
    """Samples the estimator did not use as given, since it was created: ``held`` for
    data quality (flagged or not yet), ``flagged`` implausible, and the flagged
    ``episodes`` begun."""

    clipped: int = 0
    non_finite: int = 0
    numeric_resets: int = 0
    gaps: int = 0
    held: int = 0
    flagged: int = 0
    episodes: int = 0

    def add(self, c: NDArray[np.int64]) -> None:
        self.clipped += int(c[kn.CNT_CLIPPED])
        self.non_finite += int(c[kn.CNT_NONFINITE])
        self.numeric_resets += int(c[kn.CNT_RESETS])
        self.gaps += int(c[kn.CNT_GAPS])
        self.held += int(c[kn.CNT_HELD])
        self.flagged += int(c[kn.CNT_FLAGGED])
        self.episodes += int(c[kn.CNT_EPISODES])


#: What each check means, most specific first (``REASON_*`` bits of the kernel).
CHECKS: tuple[tuple[int, str, str], ...] = (
    (kn.REASON_FROZEN, "frozen", "current frozen"),
    (kn.REASON_FLAT, "flat_topped", "current flat-topped (saturated below the clip level)"),
    (kn.REASON_SIGN, "sign_reversed", "current sign reversed"),
    (kn.REASON_ZERO, "current_lost", "current lost (none flows where the voltage drives one)"),
    (
        kn.REASON_RANGE,
        "out_of_range",
        "resistance outside what this motor can have: not its parameters, not interval means, "
        "or a converter the model does not explain",
    ),
    (kn.REASON_NIS, "inconsistent", "current inconsistent with the voltage"),
)


def check_names(bits: int) -> list[str]:
    """The names of the checks in ``bits`` (``REASON_*``), most specific first."""
    return [name for bit, name, _ in CHECKS if bits & bit]


def reason_text(bits: int) -> str | None:
    """A sentence for the most specific check in ``bits``; None if none fired."""
    for bit, _, text in CHECKS:
        if bits & bit:
            return text
    return None


class _NamedChecks:
    """``reason`` and ``check_names`` from the ``checks`` bits of the class using it."""

    checks: int

    @property
    def reason(self) -> str | None:
        return reason_text(self.checks)

    @property
    def check_names(self) -> list[str]:
        return check_names(self.checks)


@dataclass(frozen=True)
class DataQuality(_NamedChecks):
    """Whether the samples are plausible now (:attr:`DriveEstimator.data_quality`).

    While not: ``since_s`` is the time of the last good state the estimate carries as a
    prediction, ``flagged_at_s`` when the flag was raised (s, the samples' clock), and
    ``checks`` the ``REASON_*`` bits of the checks that fired.
    """

    plausible: bool
    since_s: float | None = None
    flagged_at_s: float | None = None
    checks: int = 0


@dataclass(frozen=True)
class ImplausibleEpisode(_NamedChecks):
    """A flagged episode that has ended: the last good state's time, when it was flagged
    and when the samples became plausible again (s, the samples' clock), and its checks."""

    since_s: float
    flagged_at_s: float
    ended_at_s: float
    checks: int
