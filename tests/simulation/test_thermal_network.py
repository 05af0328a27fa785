"""The plant's thermal truth (two nodes, ventilation fault, drifting ambient) against closed forms.

``thermal_network_step`` is driven directly with constant losses, so the
closed forms of the linear network apply; one run of the whole drive checks
that a scheduled fault reaches the winding.
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation import drive as dk
from dcmonitor.simulation.plant import (
    AmbientDrift,
    Converter,
    PlantParameters,
    ThermalNetwork,
    VentilationFault,
)
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import plant_vector, simulate

H_STEP = 0.05  # s; the network is stepped at the sample rate, its time constants are >= 100 s
H_LONG = 1.0  # s, for steady states (forward Euler keeps the exact fixed point)


def _pv(**kw: object) -> np.ndarray:
    return plant_vector(PlantParameters(**kw))  # type: ignore[arg-type]


def _run(pv: np.ndarray, p_cu: float, w: float, duration_s: float, rise0: float = 0.0,
         h: float = H_STEP) -> tuple[np.ndarray, float, float]:  # fmt: skip
    """Step the network; return the carry and the energy taken in and given out (J)."""
    c = np.zeros(dk.N_CARRY)
    c[dk.C_THW] = c[dk.C_THC] = rise0
    e_in = e_out = 0.0
    n = int(round(duration_s / h))
    for k in range(n):
        t = k * h
        k0, kt = pv[dk.K0C], pv[dk.KTF]
        if t >= pv[dk.FAULT_T]:
            k0, kt = k0 * pv[dk.FAULT_K0], kt * pv[dk.FAULT_FAN]
        amb = dk.ambient_offset_k(pv, t)
        e_in += (p_cu + pv[dk.KIR] * w * w) * h
        e_out += k0 * (1.0 + kt * abs(w)) * (c[dk.C_THC] - amb) * h
        dk.thermal_network_step(c, pv, p_cu, w, t, h)
    return c, e_in, e_out


def test_two_node_steady_state_is_the_series_conductances() -> None:
    pv = _pv()
    p_cu, w = 220.0, 86.0
    c, _, _ = _run(pv, p_cu, w, 24 * 3600.0, h=H_LONG)
    out = pv[dk.K0C] * (1.0 + pv[dk.KTF] * w)
    core = (p_cu + pv[dk.KIR] * w * w) / out
    assert c[dk.C_THC] == pytest.approx(core, rel=1e-4)
    assert c[dk.C_THW] == pytest.approx(core + p_cu / pv[dk.GWC], rel=1e-4)


def test_two_node_transient_is_the_matrix_exponential() -> None:
    pv = _pv()
    p_cu, w, t_end = 150.0, 40.0, 900.0
    c, _, _ = _run(pv, p_cu, w, t_end, rise0=10.0)
    hw, hc, g = pv[dk.HW], pv[dk.HC], pv[dk.GWC]
    k = pv[dk.K0C] * (1.0 + pv[dk.KTF] * w)
    a = np.array([[-g / hw, g / hw], [g / hc, -(g + k) / hc]])
    b = np.array([p_cu / hw, pv[dk.KIR] * w * w / hc])
    inf = np.linalg.solve(-a, b)
    expected = inf + expm(a * t_end) @ (np.array([10.0, 10.0]) - inf)
    np.testing.assert_allclose([c[dk.C_THW], c[dk.C_THC]], expected, rtol=1e-4)
    # Two time constants: a fast winding-to-core one (minutes) and the slow one (an hour).
    taus = sorted(-1.0 / np.linalg.eigvals(a).real)
    assert 60.0 < taus[0] < 300.0 and 2000.0 < taus[1] < 6000.0


def test_energy_taken_in_is_stored_or_given_to_the_ambient() -> None:
    pv = _pv(
        ventilation_fault=VentilationFault(start_s=600.0, conductance_factor=0.8),
        ambient_drift=AmbientDrift(rate_k_per_h=3.0, swing_k=2.0, period_s=1800.0),
    )
    c, e_in, e_out = _run(pv, 180.0, 60.0, 1800.0, rise0=5.0)
    stored = pv[dk.HW] * (c[dk.C_THW] - 5.0) + pv[dk.HC] * (c[dk.C_THC] - 5.0)
    assert e_in > 1e5
    assert e_in == pytest.approx(stored + e_out, rel=1e-10)


def test_ventilation_fault_moves_the_steady_state_to_the_faulted_conductance() -> None:
    fault = VentilationFault(start_s=0.0, conductance_factor=0.8, fan_factor=0.0)
    pv = _pv(ventilation_fault=fault)
    p_cu, w = 200.0, 86.0
    c, _, _ = _run(pv, p_cu, w, 24 * 3600.0, h=H_LONG)
    core = (p_cu + pv[dk.KIR] * w * w) / (0.8 * pv[dk.K0C])  # the fan no longer helps
    assert c[dk.C_THC] == pytest.approx(core, rel=1e-4)
    healthy, _, _ = _run(_pv(), p_cu, w, 24 * 3600.0, h=H_LONG)
    assert c[dk.C_THW] - healthy[dk.C_THW] > 20.0


def test_fault_acts_only_from_its_start() -> None:
    fault = VentilationFault(start_s=300.0, conductance_factor=0.5, fan_factor=0.0)
    before, _, _ = _run(_pv(ventilation_fault=fault), 200.0, 86.0, 300.0, rise0=40.0)
    healthy, _, _ = _run(_pv(), 200.0, 86.0, 300.0, rise0=40.0)
    assert before[dk.C_THW] == healthy[dk.C_THW]


def test_single_node_follows_a_ramping_ambient_with_a_lag_of_rate_times_tau() -> None:
    rate = 6.0  # K/h
    pv = _pv(
        thermal=ThermalNetwork(kind="single_node"),
        ambient_drift=AmbientDrift(rate_k_per_h=rate),
    )
    t_end = 6 * 3600.0
    c, _, _ = _run(pv, 0.0, 0.0, t_end, h=H_LONG)
    tau = pv[dk.HW] / pv[dk.K0C]
    r = rate / 3600.0
    # theta' = (amb - theta)/tau with amb = r t: theta = r (t - tau (1 - exp(-t/tau)))
    expected = r * (t_end - tau * -math.expm1(-t_end / tau))
    assert c[dk.C_THW] == pytest.approx(expected, rel=1e-4)
    assert dk.ambient_offset_k(pv, t_end) - c[dk.C_THW] == pytest.approx(r * tau, rel=0.01)


def test_periodic_ambient_has_its_amplitude_and_period() -> None:
    pv = _pv(ambient_drift=AmbientDrift(swing_k=4.0, period_s=1000.0))
    assert dk.ambient_offset_k(pv, 250.0) == pytest.approx(4.0)
    assert dk.ambient_offset_k(pv, 750.0) == pytest.approx(-4.0)
    assert dk.ambient_offset_k(pv, 1000.0) == pytest.approx(0.0, abs=1e-12)


def test_a_ventilation_fault_heats_the_running_drive() -> None:
    # The whole drive: the same duty with and without a fault at 5 min.
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=0.08)]
    fault = VentilationFault(start_s=300.0, conductance_factor=0.8, fan_factor=0.0)
    base = PlantParameters(motor=MotorParameters(), converter=Converter(choke_h=0.15))
    healthy = simulate(base, segs, 900.0, 200.0, initial_rise_k=50.0)
    faulty = simulate(base.model_copy(update={"ventilation_fault": fault}), segs, 900.0, 200.0,
                      initial_rise_k=50.0)  # fmt: skip
    dw = faulty.truth_column("theta_w") - healthy.truth_column("theta_w")
    np.testing.assert_array_equal(dw[:299], 0.0)
    assert dw[-1] > 2.0
    np.testing.assert_allclose(faulty.truth_column("ambient"), 0.0)
