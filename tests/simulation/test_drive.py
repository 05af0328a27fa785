"""The thyristor drive plant against closed forms and conservation laws."""

import math

import numpy as np
import pytest

from dcmonitor.physics import thermal
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation import drive as dk
from dcmonitor.simulation.plant import Converter, Gateway, PlantParameters, ThermalNetwork
from dcmonitor.simulation.schedule import Segment
from dcmonitor.simulation.simulator import measure, simulate

# No copper temperature coefficient: the resistance stays put while the motor warms.
COLD = MotorParameters(alpha=0.0)
QUIET = Gateway(voltage_noise_v=0.0, current_noise_a=0.0, adc_bits=32)


def _plant(choke_h: float = 0.0, **kw: object) -> PlantParameters:
    kw.setdefault("gateway", QUIET)
    return PlantParameters(motor=COLD, converter=Converter(choke_h=choke_h), **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("alpha_deg", [40.0, 60.0, 75.0])
def test_continuous_conduction_steady_state_matches_closed_form(alpha_deg: float) -> None:
    plant = _plant(choke_h=2.0)
    load = 0.08
    sim = simulate(plant, [Segment(0.0, load_nm_s_per_rad=load, alpha_deg=alpha_deg)], 40.0)
    vd = 2.0 * plant.converter.peak_v / math.pi * math.cos(math.radians(alpha_deg))
    b = plant.motor_friction_nm_s + load
    m = plant.motor
    current = vd / (m.Ra0 + m.ke * m.kt / b)  # Va = Ra I + ke w, kt I = b w
    speed = m.kt * current / b
    last = slice(-5, None)
    np.testing.assert_allclose(sim.truth_column("conducting")[last], 1.0, rtol=1e-9)
    np.testing.assert_allclose(sim.truth_column("va_mean")[last], vd, rtol=2e-3)
    np.testing.assert_allclose(sim.truth_column("ia_mean")[last], current, rtol=2e-3)
    np.testing.assert_allclose(sim.truth_column("omega")[last], speed, rtol=2e-3)


def test_energy_is_conserved() -> None:
    plant = _plant(choke_h=0.15)
    segments = [
        Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=0.08),
        Segment(8.0, speed_ref_rad_s=40.0, load_nm_s_per_rad=0.02, load_nm=2.0),
        Segment(14.0, enabled=False, load_nm_s_per_rad=0.02, load_nm=2.0),
    ]
    sim = simulate(plant, segments, 20.0)
    e = sim.energy_j
    m = plant.motor
    i_end, w_end = sim.final_state[0], sim.final_state[1]
    magnetic = 0.5 * (m.La + plant.converter.choke_h) * i_end**2
    kinetic = 0.5 * m.J * w_end**2
    assert e[dk.E_SOURCE] > 5e3
    assert e[dk.E_SOURCE] == pytest.approx(e[dk.E_COPPER] + e[dk.E_EMF] + magnetic, rel=1e-7)
    assert e[dk.E_EMF] == pytest.approx(e[dk.E_FRICTION] + e[dk.E_LOAD] + kinetic, rel=1e-7)


def test_light_load_without_choke_conducts_discontinuously() -> None:
    plant = _plant(gateway=Gateway(sample_semantics="instantaneous", voltage_noise_v=0.0,
                                   current_noise_a=0.0, adc_bits=32))  # fmt: skip
    sim = simulate(plant, [Segment(0.0, speed_ref_rad_s=80.0, load_nm_s_per_rad=0.01)], 20.0)
    conducting = sim.truth_column("conducting")[-5:]
    assert np.all((conducting > 0.05) & (conducting < 0.7))
    last = sim.t > 15.0
    blocked = last & (sim.ia_exact == 0.0)
    assert blocked.sum() > 0.3 * last.sum()
    assert np.all(sim.ia_exact >= 0.0)


def test_form_factor_without_choke_heats_more_than_the_mean_current_says() -> None:
    sim = simulate(_plant(), [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=0.08)], 20.0)
    ff = sim.truth_column("ia_rms")[-5:] / sim.truth_column("ia_mean")[-5:]
    assert np.all(ff > 1.15)  # model.md §9: ~1.3 with the motor's 34 mH alone


def test_speed_controller_reaches_the_reference() -> None:
    sim = simulate(_plant(choke_h=0.15), [Segment(0.0, speed_ref_rad_s=60.0, load_nm=3.0)], 30.0)
    np.testing.assert_allclose(sim.truth_column("omega")[-5:], 60.0, rtol=2e-3)


def test_coasting_drive_stops_and_blocks() -> None:
    segs = [
        Segment(0.0, speed_ref_rad_s=50.0, load_nm=2.0),
        Segment(10.0, enabled=False, load_nm=2.0),
    ]
    sim = simulate(_plant(choke_h=0.15), segs, 20.0)
    assert sim.truth_column("omega")[-1] == 0.0  # a reactive load brings it to rest
    assert np.all(sim.ia_exact[sim.t > 11.0] == 0.0)


def test_same_seed_same_samples_other_seed_other_noise() -> None:
    plant = PlantParameters()
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=0.08)]
    a = simulate(plant, segs, 3.0, seed=5)
    b = simulate(plant, segs, 3.0, seed=5)
    c = simulate(plant, segs, 3.0, seed=6)
    np.testing.assert_array_equal(a.va, b.va)
    np.testing.assert_array_equal(a.ia, b.ia)
    np.testing.assert_array_equal(a.truth, c.truth)
    assert np.any(a.ia != c.ia)


def test_chunking_does_not_change_the_run() -> None:
    plant = PlantParameters()
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=0.08), Segment(2.5, enabled=False)]
    whole = simulate(plant, segs, 6.0, chunk_s=600.0)
    parts = simulate(plant, segs, 6.0, chunk_s=1.0)
    np.testing.assert_array_equal(whole.ia_exact, parts.ia_exact)
    np.testing.assert_array_equal(whole.truth, parts.truth)


def test_adc_quantises_and_clips() -> None:
    rng = np.random.default_rng(0)
    out = measure(np.array([0.0, 0.01, 30.0, -30.0]), 0.0, 25.0, 12, rng)
    step = 50.0 / 4096
    np.testing.assert_allclose(out, [0.0, step, 25.0 - step, -25.0])


def test_two_node_winding_matches_single_node_at_full_load_steady_state() -> None:
    plant = PlantParameters()
    m = plant.motor
    i, w = 7.75, 86.0
    fan = 1.0 + m.kT * w
    theta = (i * i * m.Ra0 + m.k_ir * w * w) / (m.k0 * fan - i * i * m.Ra0 * m.alpha)
    p_cu = i * i * m.Ra0 * (1.0 + m.alpha * theta)
    core = (p_cu + m.k_ir * w * w) / (plant.core_conductance_w_per_k() * fan)
    assert core + p_cu / plant.thermal.winding_to_core_w_per_k == pytest.approx(theta, rel=1e-12)


# Speed held by a huge inertia: the converter's closed form applies (no temperature effect).
FIXED = MotorParameters(alpha=0.0, J=1e6)
LOCKED = Gateway(voltage_noise_v=0.0, current_noise_a=0.0, adc_bits=32, clock_error_ppm=0.0)


def _discontinuous_closed_form(alpha_deg: float, omega: float) -> tuple[float, float, float]:
    """Conduction fraction, mean va (V) and mean ia (A) of the bridge at a fixed speed."""
    from scipy.optimize import brentq

    vm = PlantParameters().converter.peak_v
    r, lq, e = FIXED.Ra0, FIXED.La, FIXED.ke * omega
    on = max(math.radians(alpha_deg), math.asin(e / vm))  # long pulse: not before v > E
    z, phi = math.hypot(r, 2 * math.pi * 50 * lq), math.atan2(2 * math.pi * 50 * lq, r)
    tau = math.tan(phi)

    def current(th: float) -> float:
        decay = math.exp(-(th - on) / tau)
        return vm / z * (math.sin(th - phi) - math.sin(on - phi) * decay) - e / r * (1 - decay)

    beta = brentq(current, on + 1e-6, on + math.pi - 1e-9)
    va = (vm * (math.cos(on) - math.cos(beta)) + e * (math.pi - (beta - on))) / math.pi
    return (beta - on) / math.pi, va, (va - e) / r


@pytest.mark.parametrize(("alpha_deg", "omega"), [(60.0, 80.0), (150.0, 20.0), (20.0, 300.0)])
def test_discontinuous_conduction_matches_closed_form(alpha_deg: float, omega: float) -> None:
    plant = PlantParameters(motor=FIXED, gateway=LOCKED, motor_friction_nm_s=0.0)
    sim = simulate(plant, [Segment(0.0, alpha_deg=alpha_deg)], 2.0, initial_speed_rad_s=omega)
    fraction, va, ia = _discontinuous_closed_form(alpha_deg, omega)
    assert sim.truth_column("conducting")[-1] == pytest.approx(fraction, rel=1e-5)
    assert sim.truth_column("va_mean")[-1] == pytest.approx(va, rel=1e-6)
    assert sim.truth_column("ia_mean")[-1] == pytest.approx(ia, rel=1e-5)


def test_long_pulse_survives_commutation() -> None:
    # Near top speed the EMF exceeds the pair voltage at firing: the commutated current
    # dies, and the still-applied pulse must turn the pair on at the up-crossing.
    plant = PlantParameters(motor=FIXED, gateway=LOCKED)
    means = [
        simulate(plant, [Segment(0.0, alpha_deg=a)], 1.0, initial_speed_rad_s=250.0).truth_column(
            "ia_mean"
        )[-1]
        for a in (5.0, 15.0, 30.0)
    ]
    # All turn on at asin(E/Vm); lost pulses used to halve the current at 5 deg.
    np.testing.assert_allclose(means, means[-1], rtol=1e-2)


def test_zero_speed_reference_inhibits_firing() -> None:
    sim = simulate(_plant(), [Segment(0.0, speed_ref_rad_s=0.0)], 10.0)
    assert np.all(sim.ia_exact == 0.0)
    assert np.all(sim.truth_column("omega") == 0.0)
    assert np.all(np.isnan(sim.truth_column("alpha_deg")))


def test_single_node_truth_follows_the_closed_form() -> None:
    plant = _plant(choke_h=2.0, thermal=ThermalNetwork(kind="single_node"))
    plant = plant.model_copy(update={"motor": FIXED})
    sim = simulate(plant, [Segment(0.0, alpha_deg=60.0)], 60.0, initial_speed_rad_s=80.0)
    # Second by second with the second's RMS current (the choke's current builds up first).
    theta = 0.0
    for i_rms, w in zip(sim.truth_column("ia_rms"), sim.truth_column("omega"), strict=True):
        theta = thermal.rise_after_k(FIXED, float(i_rms), float(w), theta, 1.0)
    assert sim.truth_column("theta_w")[-1] == pytest.approx(theta, rel=2e-3)


def test_gateway_clock_runs_off_true_time() -> None:
    plant = PlantParameters(gateway=Gateway(clock_error_ppm=1000.0))
    sim = simulate(plant, [Segment(0.0, speed_ref_rad_s=50.0)], 2.0)
    np.testing.assert_allclose(sim.t[[0, -1]], [0.001, 2.0])  # gateway stamps
    np.testing.assert_allclose(sim.truth_column("t"), [1.0 / 1.001, 2.0 / 1.001])  # true time
