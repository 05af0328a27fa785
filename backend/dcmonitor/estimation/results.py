"""What the estimator returns: rows of estimates, and counts of samples it could not use."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dcmonitor.estimation import kernel as kn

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

    @classmethod
    def from_kernel(cls, out: FloatArray, ambient_c: float, ra0_var_k2: FloatArray) -> Estimates:
        """Columns of the kernel's output; ``ra0_var_k2`` is the Ra0 uncertainty's variance
        of the temperature per row, K^2 (added to the filter's for ``temperature_sd_k``)."""
        return cls(
            t_s=out[:, kn.OUT_T].copy(),
            ia_hat_a=out[:, kn.OUT_IA].copy(),
            omega_rad_s=out[:, kn.OUT_OMEGA].copy(),
            theta_k=out[:, kn.OUT_THETA].copy(),
            load_torque_nm=out[:, kn.OUT_TL].copy(),
            var_ia_a2=out[:, kn.OUT_VAR].copy(),
            var_omega_rad2_s2=out[:, kn.OUT_VAR + 1].copy(),
            var_theta_k2=out[:, kn.OUT_VAR + 2].copy(),
            innovation_a=out[:, kn.OUT_INNOV].copy(),
            innovation_rms_a=out[:, kn.OUT_INNOV_RMS].copy(),
            ia_rms_a=out[:, kn.OUT_IA_RMS].copy(),
            omega_mean_rad_s=out[:, kn.OUT_OMEGA_MEAN].copy(),
            observable_fraction=out[:, kn.OUT_OBSERVABLE].copy(),
            n_samples=out[:, kn.OUT_COUNT].astype(np.int64),
            n_untrusted=out[:, kn.OUT_UNTRUSTED].astype(np.int64),
            ambient_c=ambient_c,
            temperature_sd_k=np.sqrt(np.maximum(out[:, kn.OUT_VAR + 2], 0.0) + ra0_var_k2),
            inductance_ratio=out[:, kn.OUT_LAM].copy(),
            var_inductance_ratio=out[:, kn.OUT_VAR_LAM].copy(),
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
    """Samples the estimator did not use as given, since it was created."""

    clipped: int = 0
    non_finite: int = 0
    numeric_resets: int = 0
    gaps: int = 0

    def add(self, c: NDArray[np.int64]) -> None:
        self.clipped += int(c[kn.CNT_CLIPPED])
        self.non_finite += int(c[kn.CNT_NONFINITE])
        self.numeric_resets += int(c[kn.CNT_RESETS])
        self.gaps += int(c[kn.CNT_GAPS])
