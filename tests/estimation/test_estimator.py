"""DriveEstimator: validation, safety, decimation, persistence, limits."""

import json
import math

import numpy as np
import pytest

from dcmonitor.estimation.estimator import DriveEstimator, Estimates, InvalidSamplesError
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun


def _columns(e: Estimates) -> np.ndarray:
    return np.column_stack(
        [e.t_s, e.ia_hat_a, e.omega_rad_s, e.theta_k, e.ia_rms_a, e.omega_mean_rad_s]
    )


@pytest.mark.parametrize(
    ("field", "index", "value", "message"),
    [
        ("ia", 3, math.nan, "ia[3]: not a finite number (nan)"),
        ("va", 0, math.inf, "va[0]: not a finite number (inf)"),
        ("t", 2, 0.001, "t[2]: time stamps must increase (0.001 s after 0.002 s)"),
    ],
)
def test_bad_sample_is_refused_naming_field_and_leaves_state(
    short_run: SyntheticRun, field: str, index: int, value: float, message: str
) -> None:
    est = DriveEstimator()
    est.process(short_run.t[:100], short_run.va[:100], short_run.ia[:100])
    before = est.snapshot()
    batch = {"t": short_run.t[:10] - 1.0, "va": short_run.va[:10], "ia": short_run.ia[:10]}
    batch = {k: v.copy() for k, v in batch.items()}
    batch["t"] += 2.0 - batch["t"][0] + 0.001  # after the first 100 samples
    batch["t"] = np.round(batch["t"], 3)
    batch[field][index] = value
    if field == "t":
        batch["t"][:3] = [0.001, 0.002, 0.001]
        est = DriveEstimator()
        before = est.snapshot()
    with pytest.raises(InvalidSamplesError) as err:
        est.process(batch["t"], batch["va"], batch["ia"])
    assert str(err.value) == message
    assert est.snapshot() == before


def test_batch_before_last_sample_is_refused(short_run: SyntheticRun) -> None:
    est = DriveEstimator()
    est.process(short_run.t[:100], short_run.va[:100], short_run.ia[:100])
    with pytest.raises(InvalidSamplesError, match=r"^t\[0\]: 0.1 s is not after"):
        est.process(short_run.t[99:110], short_run.va[99:110], short_run.ia[99:110])


def test_length_mismatch_is_refused() -> None:
    with pytest.raises(InvalidSamplesError, match=r"^va, ia: lengths differ from t \(2, 2, 1\)$"):
        DriveEstimator().process([1.0, 2.0], [1.0, 2.0], [1.0])


def test_state_that_overflows_is_undone_never_nan(short_run: SyntheticRun) -> None:
    est = DriveEstimator()
    est.process(short_run.t[:1000], short_run.va[:1000], short_run.ia[:1000])
    good = est.state
    t = short_run.t[1000:1010]
    out = est.process(t, np.full(10, 1e308), np.full(10, 1e300))
    assert est.counters.numeric_resets == 10
    np.testing.assert_array_equal(est.state, good)
    assert np.all(np.isfinite(_columns(out)))


def test_clipped_current_is_not_trusted(
    paper_motor: MotorParameters, short_run: SyntheticRun
) -> None:
    clip = 8.0
    est = DriveEstimator(paper_motor, EstimatorSettings(current_clip_a=clip))
    ia = np.minimum(short_run.ia, clip)  # the front end saturates
    out = est.process(short_run.t, short_run.va, ia)
    n_clipped = int(np.sum(ia >= clip))
    assert n_clipped > 100
    assert est.counters.clipped == n_clipped
    assert int(np.sum(out.n_untrusted)) == n_clipped + 1  # + the first sample (no prediction)
    assert np.all(np.isnan(out.innovation_a[ia >= clip]))


def test_gap_carries_temperature_by_the_thermal_model(paper_motor: MotorParameters) -> None:
    est = DriveEstimator(paper_motor, initial_rise_k=30.0)
    est.process([0.001, 0.002], [0.0, 0.0], [0.0, 0.0])  # at rest, no current
    theta0 = est.state[2]
    out = est.process([600.002], [0.0], [0.0])  # the gateway was away for 10 min
    assert est.counters.gaps == 1
    expected = theta0 * math.exp(-paper_motor.k0 * 600.0 / paper_motor.H)  # cooling at rest
    assert out.theta_k[0] == pytest.approx(expected, rel=1e-9)
    assert est.covariance[2, 2] > EstimatorSettings().p0_temperature_k2


def test_decimated_rows_at_the_end_of_each_interval(short_run: SyntheticRun) -> None:
    out = DriveEstimator().process(short_run.t, short_run.va, short_run.ia, every_s=1.0)
    np.testing.assert_allclose(out.t_s, np.arange(1.0, 11.0))
    assert np.all(out.n_samples == 1000)  # (0, 1], (1, 2], ... s


def test_decimation_does_not_depend_on_batch_boundaries(short_run: SyntheticRun) -> None:
    whole = DriveEstimator().process(short_run.t, short_run.va, short_run.ia, every_s=0.5)
    est = DriveEstimator()
    parts = [
        est.process(
            short_run.t[i : i + 137],
            short_run.va[i : i + 137],
            short_run.ia[i : i + 137],
            every_s=0.5,
        )
        for i in range(0, short_run.t.size, 137)
    ]
    joined = np.vstack([_columns(p) for p in parts if len(p)])
    np.testing.assert_array_equal(joined, _columns(whole))


def test_snapshot_restore_resumes_exactly(short_run: SyntheticRun) -> None:
    whole = DriveEstimator().process(short_run.t, short_run.va, short_run.ia, every_s=0.25)
    first = DriveEstimator()
    first.process(short_run.t[:4321], short_run.va[:4321], short_run.ia[:4321], every_s=0.25)
    snap = json.loads(json.dumps(first.snapshot()))  # plain data, JSON-safe
    resumed = DriveEstimator()
    resumed.restore(snap)
    rest = resumed.process(
        short_run.t[4321:], short_run.va[4321:], short_run.ia[4321:], every_s=0.25
    )
    n = len(rest)
    np.testing.assert_array_equal(_columns(rest), _columns(whole)[-n:])


def test_restore_refuses_other_model_order(short_run: SyntheticRun) -> None:
    snap = DriveEstimator().snapshot()
    with pytest.raises(ValueError, match="^states: snapshot has 3, estimator has 4$"):
        DriveEstimator(settings=EstimatorSettings(states=4)).restore(snap)


def test_observed_with_current_open_loop_without(short_run: SyntheticRun) -> None:
    running = DriveEstimator().process(short_run.t, short_run.va, short_run.ia, every_s=1.0)
    assert np.all(running.observable)
    t = np.arange(1, 3001) * 1e-3
    stopped = DriveEstimator().process(t, np.zeros(t.size), np.zeros(t.size), every_s=1.0)
    assert len(stopped) == 3
    assert not np.any(stopped.observable)


def test_set_ambient_keeps_absolute_temperature() -> None:
    est = DriveEstimator(initial_rise_k=50.0, ambient_c=20.0)
    est.set_ambient(30.0)
    assert est.state[2] == pytest.approx(40.0)
    assert est.ambient_c + est.state[2] == pytest.approx(70.0)


def test_thermal_limits_from_the_estimate(short_run: SyntheticRun) -> None:
    est = DriveEstimator()
    est.process(short_run.t, short_run.va, short_run.ia, every_s=1.0)
    lim = est.thermal_limits(105.0)
    assert 9.0 < lim.continuous_current_a < 12.0  # ~10.5 A near 80 rad/s
    assert lim.short_time_current_60s_a > lim.short_time_current_600s_a > lim.continuous_current_a
    assert lim.time_to_limit_s == math.inf  # ~4.5 A never reaches 105 K


def test_instantaneous_sampling_at_1khz_warns() -> None:
    est = DriveEstimator(settings=EstimatorSettings(sample_semantics="instantaneous"))
    assert est.warnings(1e-3) == [
        "instantaneous samples at 1000 Hz alias the converter's firing edges; "
        "use interval means or sample at >= 20000 Hz"
    ]
    assert DriveEstimator().warnings(1e-3) == []


def test_reverse_rotation_mirrors_speed_and_keeps_temperature(
    paper_motor: MotorParameters, short_run: SyntheticRun
) -> None:
    ahead = DriveEstimator(paper_motor).process(short_run.t, short_run.va, short_run.ia)
    astern = DriveEstimator(paper_motor).process(short_run.t, -short_run.va, -short_run.ia)
    np.testing.assert_allclose(astern.omega_rad_s, -ahead.omega_rad_s, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(astern.theta_k, ahead.theta_k, rtol=1e-12, atol=1e-12)
