"""GEM (gym-electric-motor) as an external plant: the sample contract, the schedule, the
converters, GEM's limits and the cache of ``benchmarks/external/gem_plant.py``.

The motor's numbers are stated here again, not taken from the module, so that a plant that
drifted from the paper's motor fails the DC-equation check.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.external import gem_env, gem_plant
from benchmarks.external.gem_plant import (
    PLANT_VERSION,
    GemLimitViolation,
    GemRun,
    cache_path,
    gem_run,
    simulate,
)

RA_OHM = 3.43
KE_VS_PER_RAD = 0.9348
B_NMS_PER_RAD = 0.0842
J_KG_M2 = 0.387
VA_LSB_V = 800.0 / 4096.0
IA_LSB_A = 50.0 / 4096.0
DURATION_S = 10.0


@pytest.fixture(scope="module")
def switching() -> GemRun:
    return simulate("switching", load_steps=False, duration_s=DURATION_S, seed=1)


@pytest.fixture(scope="module")
def averaged() -> GemRun:
    return simulate("averaged", load_steps=False, duration_s=DURATION_S, seed=1)


def _steady(run: GemRun) -> np.ndarray:
    """The last second of the 10 s runs: at 86 rad/s, no load step yet."""
    return run.t_s > 9.0


def _arrays(run: GemRun) -> list[np.ndarray]:
    return [run.t_s, run.va_v, run.ia_a, run.omega_rad_s]


def test_samples_are_1_ms_apart_and_stamped_at_the_end_of_their_interval(
    switching: GemRun,
) -> None:
    n = 10_000
    for a in [*_arrays(switching), switching.theta_k]:
        assert a.shape == (n,) and a.dtype == np.float64
    assert switching.t_s[0] == 0.001  # the first millisecond [0, 1 ms) ends at 1 ms
    np.testing.assert_allclose(np.diff(switching.t_s), 1e-3, rtol=0, atol=1e-12)
    assert switching.t_s[-1] == pytest.approx(DURATION_S, abs=1e-12)
    assert (switching.converter, switching.load_steps, switching.seed) == ("switching", False, 1)
    assert switching.duration_s == DURATION_S
    assert not switching.theta_k.any()  # GEM's winding temperature is constant


@pytest.mark.parametrize("which", ["switching", "averaged"])
def test_va_and_ia_are_12_bit_codes_of_their_ranges(
    which: str, request: pytest.FixtureRequest
) -> None:
    run: GemRun = request.getfixturevalue(which)
    for x, lsb in ((run.va_v, VA_LSB_V), (run.ia_a, IA_LSB_A)):
        codes = x / lsb
        np.testing.assert_array_equal(codes, np.round(codes))
        assert codes.min() >= -2048 and codes.max() <= 2047
        assert np.unique(codes).size > 50  # a signal, not a constant


@pytest.mark.parametrize("which", ["switching", "averaged"])
def test_interval_means_satisfy_the_motors_dc_equation(
    which: str, request: pytest.FixtureRequest
) -> None:
    """Over a steady second L di/dt averages out: mean va = Ra mean ia + ke mean omega; and
    the current is what the viscous load needs at 86 rad/s (b omega / kt)."""
    run: GemRun = request.getfixturevalue(which)
    m = _steady(run)
    va, ia, w = run.va_v[m].mean(), run.ia_a[m].mean(), run.omega_rad_s[m].mean()
    assert abs(va - (RA_OHM * ia + KE_VS_PER_RAD * w)) < 1.0  # V
    assert ia == pytest.approx(B_NMS_PER_RAD * w / KE_VS_PER_RAD, abs=0.05)
    # And over the whole run, start-up included (the current is back where it began to
    # within 8 A, so L di/dt contributes under 0.03 V to the mean).
    whole = run.va_v.mean() - RA_OHM * run.ia_a.mean() - KE_VS_PER_RAD * run.omega_rad_s.mean()
    assert abs(whole) < 1.0


def test_va_is_the_applied_voltage_switched_or_averaged(
    switching: GemRun, averaged: GemRun
) -> None:
    """Each step of the switching converter applies +240, 0 or -240 V, so a millisecond's
    mean moves in 24 V steps around the reference; the averaged converter's only spread at
    a steady speed is the front end's 0.5 V of noise."""
    assert switching.va_v[_steady(switching)].std() > 5.0
    assert averaged.va_v[_steady(averaged)].std() < 0.8


@pytest.mark.parametrize("which", ["switching", "averaged"])
def test_speed_follows_the_reference_within_the_current_limit(
    which: str, request: pytest.FixtureRequest
) -> None:
    run: GemRun = request.getfixturevalue(which)
    w, t = run.omega_rad_s, run.t_s
    assert w[0] >= 0.0 and w[0] < 0.1  # from rest
    # The reference ramps 0 -> 86 rad/s at 20 rad/s^2: 40 rad/s at 2 s.
    assert t[1999] == pytest.approx(2.0)
    assert w[1999] == pytest.approx(40.0, abs=3.0)
    assert np.all(np.abs(w[t > 8.0] - 86.0) < 0.03 * 86.0)
    assert w.max() < 1.05 * 86.0
    assert run.ia_a.max() < 16.0  # 15 A limit, plus ripple and noise


def test_the_averaged_converter_gives_nearly_the_same_speed(
    switching: GemRun, averaged: GemRun
) -> None:
    assert averaged.omega_rad_s.mean() == pytest.approx(switching.omega_rad_s.mean(), rel=5e-3)
    m = _steady(switching)
    assert averaged.omega_rad_s[m].mean() == pytest.approx(
        switching.omega_rad_s[m].mean(), abs=0.05
    )
    assert averaged.ia_a[m].mean() == pytest.approx(switching.ia_a[m].mean(), abs=0.05)
    # Not the same run: the switching converter's current has its ripple.
    assert not np.array_equal(averaged.omega_rad_s, switching.omega_rad_s)


def test_a_run_is_deterministic_and_a_shorter_one_is_the_same_schedule_cut_short(
    switching: GemRun,
) -> None:
    a = simulate("switching", load_steps=False, duration_s=1.0, seed=1)
    b = simulate("switching", load_steps=False, duration_s=1.0, seed=1)
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.omega_rad_s, switching.omega_rad_s[:1000])
    np.testing.assert_array_equal(a.t_s, switching.t_s[:1000])
    # The seed moves the noise, not GEM.
    c = simulate("switching", load_steps=False, duration_s=1.0, seed=2)
    np.testing.assert_array_equal(c.omega_rad_s, a.omega_rad_s)
    assert not np.array_equal(c.va_v, a.va_v) and not np.array_equal(c.ia_a, a.ia_a)
    assert np.abs(c.va_v - a.va_v).max() < 6 * 0.5 * np.sqrt(2) + VA_LSB_V


@pytest.mark.parametrize("converter", ["switching", "averaged"])
def test_stepping_gems_physical_system_is_stepping_its_env(converter: str) -> None:
    """The fast route skips only the env's reference, reward and callbacks."""
    fast = simulate(converter, load_steps=True, duration_s=0.2)  # type: ignore[arg-type]
    env = simulate(converter, load_steps=True, duration_s=0.2, stepping="env")  # type: ignore[arg-type]
    for x, y in zip(_arrays(fast), _arrays(env), strict=True):
        np.testing.assert_array_equal(x, y)


def test_the_cache_round_trips(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cache = tmp_path / "external"
    fresh = simulate("switching", load_steps=True, duration_s=0.5, seed=2)
    first = gem_run("switching", load_steps=True, duration_s=0.5, seed=2, cache_dir=cache)
    path = cache_path(cache, "switching", True, 0.5)
    assert path.is_file() and f"v{PLANT_VERSION}" in path.name
    assert [p.name for p in cache.iterdir()] == [path.name]  # no temporary file left
    for x, y in zip(_arrays(first), _arrays(fresh), strict=True):
        np.testing.assert_array_equal(x, y)

    def no_simulation(*_: object) -> None:
        raise AssertionError("simulated although cached")

    with monkeypatch.context() as mp:
        mp.setattr(gem_plant, "_simulate_clean", no_simulation)
        again = gem_run("switching", load_steps=True, duration_s=0.5, seed=2, cache_dir=cache)
        other_seed = gem_run("switching", load_steps=True, duration_s=0.5, seed=3, cache_dir=cache)
        with pytest.raises(AssertionError, match="simulated"):  # another run is not cached
            gem_run("averaged", load_steps=True, duration_s=0.5, seed=2, cache_dir=cache)
    for x, y in zip(_arrays(again), _arrays(first), strict=True):
        np.testing.assert_array_equal(x, y)
    assert (again.converter, again.load_steps, again.seed, again.duration_s) == (
        "switching",
        True,
        2,
        0.5,
    )
    np.testing.assert_array_equal(other_seed.omega_rad_s, first.omega_rad_s)
    assert not np.array_equal(other_seed.va_v, first.va_v)

    path.write_bytes(path.read_bytes()[:100])  # a damaged file is simulated again, replaced
    repaired = gem_run("switching", load_steps=True, duration_s=0.5, seed=2, cache_dir=cache)
    np.testing.assert_array_equal(repaired.va_v, first.va_v)
    with np.load(path) as z:
        assert int(z["plant_version"]) == PLANT_VERSION


def test_gem_is_built_with_the_papers_motor_limits_and_stepped_coulomb_load() -> None:
    env = gem_env.make_env("averaged", load_steps=True)
    psys = env.unwrapped.physical_system
    limits = dict(zip(psys.state_names, psys.limits, strict=True))
    assert limits == pytest.approx(
        dict(omega=200.0, torque=KE_VS_PER_RAD * 25.0, i=25.0, u=240.0, u_sup=240.0)
    )
    load = psys.mechanical_load
    assert load.j_total == pytest.approx(J_KG_M2)
    # d omega / dt at 50 rad/s without motor torque: -(a + b omega) / J, a from the table.
    for t_s, a_nm in ((5.0, 0.0), (25.0, 1.0), (65.0, 4.0), (150.0, 2.0), (240.0, 3.0)):
        dw = load.mechanical_ode(t_s, np.array([50.0]), 0.0)[0]
        assert dw == pytest.approx(-(a_nm + B_NMS_PER_RAD * 50.0) / J_KG_M2, rel=1e-12)
    no_steps = gem_env.make_env("averaged", load_steps=False).unwrapped
    dw = no_steps.physical_system.mechanical_load.mechanical_ode(65.0, np.array([50.0]), 0.0)[0]
    assert dw == pytest.approx(-B_NMS_PER_RAD * 50.0 / J_KG_M2, rel=1e-12)


@pytest.mark.parametrize("stepping", ["physical_system", "env"])
def test_exceeding_gems_limits_raises(stepping: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A run GEM would end early is an error, not a short run (here a 10 rad/s limit that the
    start-up passes at 0.5 s)."""
    monkeypatch.setattr(gem_env, "OMEGA_LIMIT_RAD_S", 10.0)
    with pytest.raises(GemLimitViolation, match="omega=10"):
        simulate("averaged", load_steps=False, duration_s=1.0, stepping=stepping)  # type: ignore[arg-type]


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="converter"):
        simulate("pwm", load_steps=False, duration_s=1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="duration_s"):
        simulate("averaged", load_steps=False, duration_s=0.0005)
    with pytest.raises(ValueError, match="stepping"):
        simulate("averaged", load_steps=False, duration_s=1.0, stepping="gym")  # type: ignore[arg-type]
