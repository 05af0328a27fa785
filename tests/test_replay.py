"""The replay engine: chunking, ambient changes, limits per row."""

import math

import numpy as np

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.physics import thermal
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.replay import replay
from dcmonitor.simulation.ripple_plant import SyntheticRun


def test_chunk_size_does_not_change_the_result(short_run: SyntheticRun) -> None:
    whole = replay(short_run.t, short_run.va, short_run.ia, chunk_rows=10**6)
    chunked = replay(short_run.t, short_run.va, short_run.ia, chunk_rows=777)
    np.testing.assert_array_equal(whole.matrix(), chunked.matrix())


def test_rows_are_the_estimators_rows(short_run: SyntheticRun) -> None:
    res = replay(short_run.t, short_run.va, short_run.ia, every_s=2.0)
    direct = DriveEstimator().process(short_run.t, short_run.va, short_run.ia, every_s=2.0)
    np.testing.assert_array_equal(res.columns["theta"], direct.theta_k)
    np.testing.assert_array_equal(res.columns["omega"], direct.omega_rad_s)
    np.testing.assert_array_equal(res.columns["observable"], direct.observable.astype(float))


def test_limits_per_row_follow_the_mean_speed(short_run: SyntheticRun) -> None:
    res = replay(short_run.t, short_run.va, short_run.ia, theta_max_k=80.0)
    p = MotorParameters()
    w = DriveEstimator().process(short_run.t, short_run.va, short_run.ia, every_s=1.0)
    expected = [thermal.continuous_current_limit_a(p, s, 80.0) for s in w.omega_mean_rad_s]
    np.testing.assert_allclose(res.columns["i_continuous_a"], expected, rtol=1e-12)
    t_lim = res.columns["time_to_limit_s"]
    assert 0.0 < t_lim[0] < t_lim[1] < t_lim[2] < math.inf  # the start-up current is heavy
    assert np.all(t_lim[3:] == math.inf)  # ~4.5 A never reaches 80 K


def test_ambient_noise_below_the_step_does_not_split(short_run: SyntheticRun) -> None:
    rng = np.random.default_rng(2)
    ambient = 25.0 + rng.uniform(-0.02, 0.02, short_run.t.size)
    res = replay(short_run.t, short_run.va, short_run.ia, ambient_c=ambient)
    assert np.all(res.columns["ambient_c"] == ambient[0])


def test_ambient_step_keeps_the_winding_temperature(short_run: SyntheticRun) -> None:
    ambient = np.where(short_run.t <= 5.0, 20.0, 25.0)
    res = replay(short_run.t, short_run.va, short_run.ia, ambient_c=ambient)
    temp = res.columns["temperature_c"]
    # One step of ambient moves theta by -5 K and leaves the absolute temperature continuous.
    assert abs(temp[5] - temp[4]) < 0.5
    assert res.columns["theta"][5] < res.columns["theta"][4] - 4.0


def test_rows_carry_the_temperature_standard_deviation(short_run: SyntheticRun) -> None:
    res = replay(short_run.t, short_run.va, short_run.ia, every_s=2.0, chunk_rows=777)
    direct = DriveEstimator().process(short_run.t, short_run.va, short_run.ia, every_s=2.0)
    sd = res.columns["temperature_sd_k"]
    np.testing.assert_array_equal(sd, direct.temperature_sd_k)
    assert np.all(np.diff(sd) < 0.0)  # current flows: it shrinks
    # The filter's own sd under sqrt of the initial 100 K^2, and Ra0 known to 5 % (a
    # datasheet's) adds (1 + alpha theta) 0.05 / alpha, 12.5 K and more, in quadrature.
    filter_sd = np.sqrt(direct.var_theta_k2)
    assert np.all(filter_sd < 10.0)
    ra0_sd = (1.0 + 0.004 * direct.theta_k) * 0.05 / 0.004
    np.testing.assert_allclose(sd, np.hypot(filter_sd, ra0_sd), rtol=1e-12)
