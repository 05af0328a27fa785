"""The PWM chopper drive plant against closed forms and conservation laws.

Closed forms at a speed held by a huge inertia (J = 1e6 kg*m^2, alpha = 0), with
unipolar modulation at index m, DC link Vdc, carrier f, dead time t_d and
L = La + Lch (see ``chopper.py``):

- mean va = m Vdc - sign(i) 2 t_d f Vdc: per carrier period each leg makes one
  transition whose incoming switch would carry the current (leg A's rising edge
  and leg B's falling edge for i > 0; the other two for i < 0); the freewheeling
  diode holds the old level through the dead time, so each leg loses t_d Vdc
  against the current per period, and the other transitions are not delayed;
- mean ia = (mean va - ke omega) / Ra0 (no mean voltage across L in steady state);
- ripple at 2 f, peak to peak Vdc |m| (1 - |m|) / (2 L f) (small-ripple limit);
- m = 0 and 0 < E < 2 t_d f Vdc: both legs switch together, so v = 0 but for the dead
  times; the current falls from 0 to i_neg = -(E/Ra0)(1 - exp(-a/tau)) over
  a = T/2 - t_d, then the diodes put +Vdc on it until it is back at zero after
  t_r = tau ln(1 + Ra0 |i_neg| / (Vdc - E)), and the bridge blocks (va = E) for the
  rest of the dead time;
- switched off with i0 > 0: L di/dt = -Vdc - Ra0 i - E through the diodes, zero after
  t_z = tau ln(1 + Ra0 i0 / (Vdc + E)), tau = L / Ra0, returning
  Vdc (tau i0 - t_z (Vdc + E) / Ra0) to the link.
"""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation import drive as dk
from dcmonitor.simulation.plant import (
    AmbientDrift,
    Chopper,
    Converter,
    Gateway,
    PlantParameters,
    VentilationFault,
)
from dcmonitor.simulation.schedule import Segment, schedule_array
from dcmonitor.simulation.simulator import simulate

FIXED = MotorParameters(alpha=0.0, J=1e6)  # the speed stays put, the resistance too
COLD = MotorParameters(alpha=0.0)


def _gateway(clock_error_ppm: float = 0.0, semantics: str = "interval_mean") -> Gateway:
    return Gateway(voltage_noise_v=0.0, current_noise_a=0.0, adc_bits=32,
                   clock_error_ppm=clock_error_ppm, sample_semantics=semantics)  # type: ignore[arg-type]  # fmt: skip


def _held(chopper: Chopper, gateway: Gateway | None = None) -> PlantParameters:
    return PlantParameters(motor=FIXED, motor_friction_nm_s=0.0, converter=chopper,
                           gateway=gateway or _gateway())  # fmt: skip


@pytest.mark.parametrize(
    ("m", "omega", "dead_time_s", "choke_h", "carrier_hz"),
    [
        (0.5, 120.0, 2e-6, 0.0, 10_000.0),  # motoring, i > 0
        (0.2, 100.0, 2e-6, 0.1, 20_000.0),  # braking, i < 0: the dead time raises va
        (-0.6, -150.0, 4e-6, 0.0, 5_000.0),  # motoring in reverse, i < 0
        (0.5, 120.0, 0.0, 0.0, 10_000.0),
    ],
)
def test_mean_voltage_and_current_match_the_dead_time_closed_form(
    m: float, omega: float, dead_time_s: float, choke_h: float, carrier_hz: float
) -> None:
    chopper = Chopper(dead_time_s=dead_time_s, choke_h=choke_h, carrier_hz=carrier_hz)
    sim = simulate(_held(chopper), [Segment(0.0, duty=m)], 3.0, initial_speed_rad_s=omega)
    ia = sim.truth_column("ia_mean")[-2:]
    vdc = chopper.dc_link_v
    v = m * vdc - math.copysign(1.0, ia[-1]) * 2.0 * dead_time_s * carrier_hz * vdc  # bridge
    assert abs(ia[-1]) > 2.0  # far from reversing: the ripple is a fraction of an ampere
    # The huge inertia still lets the speed drift by ~1e-5 rad/s per second: use the last
    # second's mean speed, and the inductive drops of the current's drift (di, over 1 s).
    w = sim.truth_column("omega")[-2:].mean()
    di = ia[-1] - ia[-2]
    assert sim.truth_column("va_mean")[-1] == pytest.approx(v - choke_h * di, rel=1e-10)
    expected = (v - FIXED.ke * w - (FIXED.La + choke_h) * di) / FIXED.Ra0
    assert ia[-1] == pytest.approx(expected, rel=1e-9)
    assert sim.truth_column("conducting")[-1] == 1.0


@pytest.mark.parametrize(
    ("m", "choke_h", "fs_hz", "omega"),
    [(0.5, 0.0, 80_000.0, 120.0), (-0.2, 0.05, 100_000.0, -50.0)],
)
def test_current_ripple_is_the_unipolar_closed_form_at_twice_the_carrier(
    m: float, choke_h: float, fs_hz: float, omega: float
) -> None:
    # No dead time, the clock locked: instantaneous samples fall on the switching instants
    # (every T/8 for m = 0.5, every T/10 for m = -0.2), where the current peaks.
    chopper = Chopper(dead_time_s=0.0, choke_h=choke_h)
    plant = _held(chopper, _gateway(semantics="instantaneous"))
    sim = simulate(plant, [Segment(0.0, duty=m)], 0.6, fs_hz, initial_speed_rad_s=omega)
    per_period = int(round(fs_hz / chopper.carrier_hz))
    last = sim.ia_exact[-per_period:]
    inductance = FIXED.La + choke_h
    ripple = chopper.dc_link_v * abs(m) * (1.0 - abs(m)) / (2.0 * inductance * chopper.carrier_hz)
    assert last.max() - last.min() == pytest.approx(ripple, rel=1e-5)
    half = per_period // 2  # the two halves of a period carry the same ripple
    np.testing.assert_allclose(last[half:], last[:half], rtol=0, atol=1e-6 * ripple)


def test_energy_is_conserved() -> None:
    plant = PlantParameters(motor=COLD, converter=Chopper(choke_h=0.05),
                            gateway=Gateway(voltage_noise_v=0.0, current_noise_a=0.0))  # fmt: skip
    segments = [
        Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=0.08),
        Segment(6.0, speed_ref_rad_s=30.0, load_nm_s_per_rad=0.02),  # braking
        Segment(10.0, speed_ref_rad_s=-40.0, load_nm_s_per_rad=0.02, load_nm=2.0),  # reversing
        Segment(15.0, enabled=False, load_nm_s_per_rad=0.02, load_nm=2.0),  # coasting
    ]
    sim = simulate(plant, segments, 20.0)
    e = sim.energy_j
    m = plant.motor
    i_end, w_end = sim.final_state[0], sim.final_state[1]
    magnetic = 0.5 * (m.La + plant.converter.choke_h) * i_end**2
    kinetic = 0.5 * m.J * w_end**2
    assert e[dk.E_SOURCE] > 5e3
    assert w_end < -5.0  # it did reverse
    assert e[dk.E_SOURCE] == pytest.approx(e[dk.E_COPPER] + e[dk.E_EMF] + magnetic, rel=1e-9)
    assert e[dk.E_EMF] == pytest.approx(e[dk.E_FRICTION] + e[dk.E_LOAD] + kinetic, rel=1e-9)


def test_speed_controller_reaches_the_reference_and_brakes() -> None:
    plant = PlantParameters(motor=COLD, converter=Chopper(), gateway=_gateway(30.0))
    segs = [
        Segment(0.0, speed_ref_rad_s=60.0, load_nm_s_per_rad=0.02, load_nm=3.0),
        Segment(15.0, speed_ref_rad_s=20.0, load_nm_s_per_rad=0.02, load_nm=3.0),
    ]
    sim = simulate(plant, segs, 25.0)
    omega = sim.truth_column("omega")
    t = sim.truth_column("t")
    np.testing.assert_allclose(omega[(t > 10.0) & (t < 15.0)], 60.0, rtol=2e-3)
    # The ramp (20 rad/s^2) asks for more deceleration than the load gives (about 10 rad/s^2):
    # regenerative braking with a negative current. Coasting, the drive would still turn at
    # 33 rad/s 2.5 s after the step.
    assert np.all(sim.ia_exact[(sim.t > 15.5) & (sim.t < 16.9)] < -1.0)
    assert omega[t > 17.5][0] < 21.0
    np.testing.assert_allclose(omega[t > 20.0], 20.0, rtol=2e-3)


@pytest.mark.parametrize("emf_v", [3.0, 8.0])
def test_a_current_reaching_zero_in_a_dead_time_stays_zero_until_it_ends(emf_v: float) -> None:
    chopper = Chopper()
    plant = _held(chopper)
    sim = simulate(plant, [Segment(0.0, duty=0.0)], 2.0, initial_speed_rad_s=emf_v / FIXED.ke)
    r, vdc, f, td = FIXED.Ra0, chopper.dc_link_v, chopper.carrier_hz, chopper.dead_time_s
    assert emf_v < 2.0 * td * f * vdc  # no steady current of either sign
    tau = FIXED.La / r
    a = 0.5 / f - td
    i_neg = -(emf_v / r) * -math.expm1(-a / tau)
    i_back = (vdc - emf_v) / r  # where the diodes' +Vdc drives the current
    t_r = tau * math.log(1.0 + r * abs(i_neg) / (vdc - emf_v))
    charge = -(emf_v / r) * (a + tau * math.expm1(-a / tau)) + i_back * t_r + tau * i_neg
    assert 0.0 < t_r < td
    assert sim.truth_column("conducting")[-1] == pytest.approx(
        1.0 - 2.0 * f * (td - t_r), rel=1e-10
    )
    assert sim.truth_column("ia_mean")[-1] == pytest.approx(2.0 * f * charge, rel=1e-8)
    va = 2.0 * f * (vdc * t_r + emf_v * (td - t_r))  # 0, +Vdc back to zero, then the EMF
    assert sim.truth_column("va_mean")[-1] == pytest.approx(va, rel=1e-8)


def test_switched_off_the_current_decays_into_the_link_then_the_bridge_blocks() -> None:
    fs = 100_000.0
    chopper = Chopper(carrier_phase=0.1)  # periods start at (n - 0.1)/f: 0.19999 s, 0.20009 s
    plant = _held(chopper, _gateway(semantics="instantaneous"))
    segs = [Segment(0.0, duty=0.5), Segment(0.2, enabled=False)]
    t_off, n_off = 0.20009, 20009  # the first period start after the segment: switches off
    before = simulate(plant, segs, n_off / fs, fs, initial_speed_rad_s=120.0)
    sim = simulate(plant, segs, 0.21, fs, initial_speed_rad_s=120.0)
    i0 = sim.ia_exact[n_off - 1]
    e = FIXED.ke * sim.final_state[1]
    vdc, r = chopper.dc_link_v, FIXED.Ra0
    tau = FIXED.La / r
    t_z = tau * math.log(1.0 + r * i0 / (vdc + e))
    first_zero = sim.t[np.flatnonzero((sim.ia_exact == 0.0) & (sim.t > t_off))[0]]
    assert t_off + t_z <= first_zero < t_off + t_z + 1.0 / fs
    assert np.all(sim.ia_exact[sim.t >= first_zero] == 0.0)
    np.testing.assert_allclose(sim.va_exact[sim.t >= first_zero], e, rtol=1e-9)  # EMF
    returned = vdc * (tau * i0 - t_z * (vdc + e) / r)
    assert before.energy_j[dk.E_SOURCE] - sim.energy_j[dk.E_SOURCE] == pytest.approx(
        returned, rel=1e-9
    )


def test_carrier_is_not_locked_to_the_sample_clock() -> None:
    # Interval means over T_s = N T / (1 + eps) (N = 10 carrier periods of the true clock):
    # the window misses a sliver eps T_s whose voltage is 0 or Vdc as the carrier's
    # phase drifts through the sample grid, so the means beat by Vdc * eps peak to peak.
    def run(ppm: float, semantics: str) -> np.ndarray:
        plant = _held(Chopper(dead_time_s=0.0), _gateway(ppm, semantics))
        sim = simulate(plant, [Segment(0.0, duty=0.5)], 4.0, initial_speed_rad_s=120.0)
        return sim.va_exact[200:]

    locked, drifting = run(0.0, "interval_mean"), run(30.0, "interval_mean")
    assert np.ptp(locked) < 1e-8
    assert np.ptp(drifting) == pytest.approx(300.0 * 30e-6, rel=1e-5)
    # Instantaneous samples: always the same instant of the period when locked; over the
    # beat (1.7 s) as often on a pulse (Vdc) as the duty of the pulses (m = 0.5).
    locked, drifting = run(0.0, "instantaneous"), run(30.0, "instantaneous")
    np.testing.assert_array_equal(locked, 0.0)
    assert set(np.unique(drifting)) == {0.0, 300.0}
    assert np.mean(drifting == 300.0) == pytest.approx(0.5, abs=0.02)


def test_same_seed_same_samples_other_seed_other_noise() -> None:
    plant = PlantParameters(converter=Chopper())
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=0.08)]
    a = simulate(plant, segs, 3.0, seed=5)
    b = simulate(plant, segs, 3.0, seed=5)
    c = simulate(plant, segs, 3.0, seed=6)
    np.testing.assert_array_equal(a.va, b.va)
    np.testing.assert_array_equal(a.ia, b.ia)
    np.testing.assert_array_equal(a.truth, c.truth)
    assert np.any(a.ia != c.ia)


def test_chunking_does_not_change_the_run() -> None:
    plant = PlantParameters(converter=Chopper(carrier_phase=0.3))
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=0.08), Segment(2.5, enabled=False)]
    whole = simulate(plant, segs, 6.0, chunk_s=600.0)
    parts = simulate(plant, segs, 6.0, chunk_s=1.0)
    np.testing.assert_array_equal(whole.ia_exact, parts.ia_exact)
    np.testing.assert_array_equal(whole.truth, parts.truth)


def test_bad_chopper_parameters_are_rejected_naming_the_field() -> None:
    with pytest.raises(ValidationError, match="carrier_hz") as slow:
        Chopper(carrier_hz=500.0)
    assert slow.value.errors()[0]["loc"] == ("carrier_hz",)
    with pytest.raises(ValidationError) as long:
        Chopper(dead_time_s=6e-6)
    assert long.value.errors()[0]["loc"] == ("dead_time_s",)
    assert long.value.errors()[0]["msg"] == (
        "Value error, dead_time_s: 6e-06 s is more than 5 % of the carrier period (0.0001 s)"
    )
    assert Chopper(carrier_hz=20_000.0, dead_time_s=2.5e-6).dead_time_s == 2.5e-6
    with pytest.raises(ValidationError, match="dead_time_s"):
        Chopper(carrier_hz=20_000.0, dead_time_s=2.6e-6)
    with pytest.raises(ValueError, match=r"^duty: must be within -1..1 \(1.5 from 2.0 s\)$"):
        schedule_array([Segment(0.0), Segment(2.0, duty=1.5)])


def test_the_converter_kind_selects_the_model() -> None:
    assert PlantParameters().converter == Converter()
    plant = PlantParameters.model_validate({"converter": {"kind": "chopper", "dc_link_v": 400}})
    assert plant.converter == Chopper(dc_link_v=400.0)
    with pytest.raises(ValidationError, match="choke_h"):
        PlantParameters.model_validate({"converter": {"kind": "chopper", "choke_h": -1.0}})


def test_a_ventilation_fault_heats_the_chopper_drive() -> None:
    segs = [Segment(0.0, speed_ref_rad_s=86.0, load_nm_s_per_rad=0.08)]
    fault = VentilationFault(start_s=200.0, conductance_factor=0.8, fan_factor=0.0)
    base = PlantParameters(converter=Chopper(carrier_hz=2_000.0),
                           ambient_drift=AmbientDrift(rate_k_per_h=3.0))  # fmt: skip
    healthy = simulate(base, segs, 600.0, 200.0, initial_rise_k=50.0)
    faulty = simulate(base.model_copy(update={"ventilation_fault": fault}), segs, 600.0, 200.0,
                      initial_rise_k=50.0)  # fmt: skip
    dw = faulty.truth_column("theta_w") - healthy.truth_column("theta_w")
    np.testing.assert_array_equal(dw[:199], 0.0)
    assert np.all(np.diff(dw[200:]) > 0.0)
    assert dw[-1] > 1.0
    t = faulty.truth_column("t")
    np.testing.assert_allclose(faulty.truth_column("ambient"), 3.0 * t / 3600.0, rtol=1e-12)
    assert healthy.truth_column("theta_w")[-1] > 50.0  # heated by the 7.75 A load
