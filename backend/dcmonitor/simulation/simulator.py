"""Run the drive plant and the gateway: samples a gateway sends, and the truth.

``simulate(plant, segments, duration_s, fs_hz, seed)`` runs the plant's
converter (the thyristor kernel of ``drive.py`` or the PWM chopper kernel of
``chopper.py``, chosen by ``plant.converter.kind``) and returns the gateway's
samples (``t`` s, ``va`` V, ``ia`` A: interval means stamped at each
interval's end, or instantaneous, with noise, quantisation and clipping) and
one truth row per second.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dcmonitor.simulation import chopper as ck
from dcmonitor.simulation import drive as dk
from dcmonitor.simulation.plant import Chopper, Gateway, PlantParameters
from dcmonitor.simulation.schedule import Segment, schedule_array

FloatArray = NDArray[np.float64]

TRUTH_COLUMNS = ("t", "omega", "theta_w", "theta_c", "ia_mean", "ia_rms", "load_torque",
                 "va_mean", "alpha_deg", "conducting", "ambient")  # fmt: skip
TRUTH_UNITS = ("s", "rad/s", "K", "K", "A", "A", "N*m", "V", "deg", "fraction of time",
               "K above the reference ambient")  # fmt: skip


@dataclass(frozen=True)
class Simulation:
    """Gateway samples and the plant's truth (columns of :data:`TRUTH_COLUMNS`).

    On a chopper plant ``alpha_deg`` is NaN and ``conducting`` is the fraction
    of time the bridge is not blocked.
    """

    t: FloatArray
    va: FloatArray
    ia: FloatArray
    truth: FloatArray  # (seconds, N_TRUTH)
    va_exact: FloatArray  # before the measurement chain
    ia_exact: FloatArray
    energy_j: FloatArray  # (N_ENERGY,), see drive.E_*
    final_state: FloatArray  # [ia A, omega rad/s, theta_w K, theta_c K]

    def truth_column(self, name: str) -> FloatArray:
        return self.truth[:, TRUTH_COLUMNS.index(name)]


def plant_vector(plant: PlantParameters) -> FloatArray:
    m = plant.motor.at_ambient(plant.ambient_c)
    cv, ct, th = plant.converter, plant.controller, plant.thermal
    pv = np.zeros(dk.N_PLANT)
    pv[dk.RA0], pv[dk.LA], pv[dk.KE], pv[dk.KT], pv[dk.ALPHA] = m.Ra0, m.La, m.ke, m.kt, m.alpha
    pv[dk.JM], pv[dk.BM], pv[dk.LCH] = m.J, plant.motor_friction_nm_s, cv.choke_h
    if isinstance(cv, Chopper):
        pv[dk.VDC], pv[dk.FPWM], pv[dk.TDEAD] = cv.dc_link_v, cv.carrier_hz, cv.dead_time_s
        pv[dk.PHASE], pv[dk.CONV_KIND] = cv.carrier_phase, 1.0
    else:
        pv[dk.VM], pv[dk.WM] = cv.peak_v, 2.0 * np.pi * cv.mains_hz
        pv[dk.AMIN], pv[dk.AMAX] = np.radians(cv.alpha_min_deg), np.radians(cv.alpha_max_deg)
    pv[dk.KPW], pv[dk.KIW], pv[dk.ILIM] = (
        ct.speed_kp_a_per_rad_s,
        ct.speed_ki_a_per_rad,
        ct.current_limit_a,
    )
    pv[dk.KPI], pv[dk.KII], pv[dk.RAMP] = (
        ct.current_kp_v_per_a,
        ct.current_ki_v_per_a_s,
        ct.speed_ramp_rad_s2,
    )
    pv[dk.KTF], pv[dk.KIR] = m.kT, m.k_ir
    if th.kind == "single_node":
        pv[dk.HW], pv[dk.HC], pv[dk.K0C], pv[dk.SINGLE] = m.H, m.H, m.k0, 1.0
        pv[dk.GWC] = 1.0
    else:
        pv[dk.HW] = th.winding_share * m.H
        pv[dk.HC] = (1.0 - th.winding_share) * m.H
        pv[dk.GWC] = th.winding_to_core_w_per_k
        pv[dk.K0C] = plant.core_conductance_w_per_k()
    fault = plant.ventilation_fault
    pv[dk.FAULT_T] = np.inf if fault is None else fault.start_s
    pv[dk.FAULT_K0] = 1.0 if fault is None else fault.conductance_factor
    pv[dk.FAULT_FAN] = 1.0 if fault is None else fault.fan_factor
    drift = plant.ambient_drift
    pv[dk.AMB_RATE] = drift.rate_k_per_h / 3600.0
    pv[dk.AMB_SWING] = drift.swing_k
    pv[dk.AMB_PERIOD] = drift.period_s
    return pv


def measure(
    exact: FloatArray, noise_sd: float, full_scale: float, bits: int, rng: np.random.Generator
) -> FloatArray:
    """The ADC: add noise, quantise to ``bits`` over +-full_scale, clip at the rails."""
    step = 2.0 * full_scale / 2.0**bits
    noisy = exact + rng.normal(0.0, noise_sd, exact.size) if noise_sd > 0 else exact.copy()
    return np.clip(np.round(noisy / step) * step, -full_scale, full_scale - step)


class PlantStream:
    """The drive plant advanced piece by piece (a live gateway), exact samples only.

    ``advance(n)`` integrates the next ``n`` samples (a whole number of seconds
    keeps truth rows aligned) and returns the exact interval means and
    instantaneous values; :func:`measure` turns them into what an ADC sends.
    """

    def __init__(self, plant: PlantParameters, segments: list[Segment], per_s: int,
                 substeps: int = 20, initial_rise_k: float = 0.0,
                 initial_speed_rad_s: float = 0.0) -> None:  # fmt: skip
        self.per_s = per_s
        self.substeps = substeps
        self.pv = plant_vector(plant)
        self.sched = schedule_array(segments)
        # The gateway counts per_s samples per second of its own clock.
        self.true_fs = per_s * (1.0 + plant.gateway.clock_error_ppm * 1e-6)
        self.chopper = plant.converter.kind == "chopper"
        self.carry = np.zeros(ck.N_CARRY if self.chopper else dk.N_CARRY)
        self.carry[dk.C_W] = initial_speed_rad_s
        self.carry[dk.C_WREF] = initial_speed_rad_s
        self.carry[dk.C_THW] = initial_rise_k
        self.carry[dk.C_THC] = initial_rise_k
        self.carry[dk.C_HC_IDX] = -1.0
        self.carry[dk.C_TFIRE] = np.inf
        if self.chopper:
            ck.init_carry(self.carry, self.pv)
        self.energy = np.zeros(dk.N_ENERGY)
        self.k = 0  # samples done

    def advance_into(self, n: int, va: FloatArray, ia: FloatArray, va_i: FloatArray,
                     ia_i: FloatArray, truth: FloatArray) -> None:  # fmt: skip
        kernel = ck.simulate_chopper_kernel if self.chopper else dk.simulate_kernel
        kernel(
            self.pv, self.sched, self.k, self.k + n, self.true_fs, self.substeps,
            self.carry, self.per_s, va, ia, va_i, ia_i, truth, self.energy,
        )  # fmt: skip
        self.k += n

    def advance(self, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The next ``n`` samples: gateway time stamps (s), exact interval-mean va (V), ia (A)."""
        va, ia, va_i, ia_i = (np.empty(n) for _ in range(4))
        truth = np.zeros((max(0, (self.k + n) // self.per_s - self.k // self.per_s), dk.N_TRUTH))
        t = (self.k + 1 + np.arange(n)) / self.per_s
        self.advance_into(n, va, ia, va_i, ia_i, truth)
        return t, va, ia


def simulate(
    plant: PlantParameters,
    segments: list[Segment],
    duration_s: float,
    fs_hz: float = 1000.0,
    seed: int = 1,
    *,
    substeps: int = 20,
    initial_rise_k: float = 0.0,
    initial_speed_rad_s: float = 0.0,
    chunk_s: float = 600.0,
    progress: Callable[[float], None] | None = None,
) -> Simulation:
    """Simulate ``duration_s`` of the drive sampled at ``fs_hz`` (an integer number per second).

    Sample times ``t`` are the gateway's (``k / fs_hz``); the truth's ``t`` is
    true time, which differs by ``gateway.clock_error_ppm``. The schedule runs
    on true time. Deterministic for a given seed: the seed drives the
    measurement noise only.
    """
    per_s = int(round(fs_hz))
    if per_s <= 0 or abs(per_s - fs_hz) > 1e-9:
        raise ValueError(f"fs_hz: must be a whole number of samples per second ({fs_hz})")
    n = int(round(duration_s * per_s))
    if n <= 0:
        raise ValueError(f"duration_s: must be > 0 ({duration_s})")
    stream = PlantStream(plant, segments, per_s, substeps, initial_rise_k, initial_speed_rad_s)
    va = np.empty(n)
    ia = np.empty(n)
    va_i = np.empty(n)
    ia_i = np.empty(n)
    truth = np.zeros((n // per_s, dk.N_TRUTH))
    chunk = max(1, int(chunk_s)) * per_s  # whole seconds, so truth rows never straddle
    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        stream.advance_into(hi - lo, va[lo:hi], ia[lo:hi], va_i[lo:hi], ia_i[lo:hi],
                            truth[lo // per_s : hi // per_s])  # fmt: skip
        if progress is not None:
            progress(hi / per_s)
    carry, energy = stream.carry, stream.energy
    gw: Gateway = plant.gateway
    # One generator per channel: the current noise does not depend on the voltage's.
    rng_v, rng_i = np.random.default_rng(seed).spawn(2)
    src_v, src_i = (va, ia) if gw.sample_semantics == "interval_mean" else (va_i, ia_i)
    va_meas = measure(src_v, gw.voltage_noise_v, gw.voltage_range_v, gw.adc_bits, rng_v)
    ia_meas = measure(src_i, gw.current_noise_a, gw.current_range_a, gw.adc_bits, rng_i)
    t = np.arange(1, n + 1) / per_s
    final = np.array([carry[dk.C_I], carry[dk.C_W], carry[dk.C_THW], carry[dk.C_THC]])
    return Simulation(t, va_meas, ia_meas, truth, src_v, src_i, energy, final)
