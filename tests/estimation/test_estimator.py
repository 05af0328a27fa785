"""DriveEstimator: validation, safety, decimation, persistence, limits."""

import json
import math

import numpy as np
import pytest

from dcmonitor.estimation.estimator import DriveEstimator, InvalidSamplesError
from dcmonitor.estimation.results import Estimates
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
    snap = DriveEstimator(settings=EstimatorSettings(states=3)).snapshot()
    with pytest.raises(ValueError, match="^states: snapshot has 3, estimator has 5$"):
        DriveEstimator().restore(snap)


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


def _running(short_run: SyntheticRun, n: int = 10_000) -> DriveEstimator:
    est = DriveEstimator()
    est.process(short_run.t[:n], short_run.va[:n], short_run.ia[:n], every_s=1.0)
    return est


@pytest.mark.parametrize("gap_s", [0.06, 600.0, 86_400.0, 1e7])
def test_gap_at_a_runaway_current_stays_finite(gap_s: float) -> None:
    est = DriveEstimator()
    est.process([0.001, 0.002], [110.0, 110.0], [30.0, 30.0])  # far above any safe current
    out = est.process([0.002 + gap_s], [110.0], [30.0])
    assert est.counters.gaps == 1
    assert est.counters.numeric_resets == 0
    assert np.all(np.isfinite(est.state)) and np.all(np.isfinite(est.covariance))
    assert 0.0 <= out.theta_k[0] < 1000.0
    est.thermal_limits(105.0)  # defined, no exception


def test_short_gap_keeps_the_speed(short_run: SyntheticRun) -> None:
    est = _running(short_run, 9_000)
    before = est.state[1]
    # 60 ms of samples lost, then the stream goes on.
    out = est.process(short_run.t[9_060:], short_run.va[9_060:], short_run.ia[9_060:])
    assert est.counters.gaps == 1
    assert out.omega_rad_s[0] == pytest.approx(before, abs=1e-9)
    assert abs(out.omega_rad_s[-1] / short_run.truth[-1, 1] - 1.0) < 0.005


def test_long_gap_widens_speed_and_temperature_uncertainty(short_run: SyntheticRun) -> None:
    est = _running(short_run)
    var_before = est.covariance
    est.process([short_run.t[-1] + 3600.0], [100.0], [5.0])
    var_after = est.covariance
    assert var_after[1, 1] > 1000.0 * var_before[1, 1]  # it may have stopped meanwhile
    assert var_after[2, 2] > var_before[2, 2]


def test_thermal_limits_do_not_depend_on_recording(short_run: SyntheticRun) -> None:
    per_sample = DriveEstimator()
    per_sample.process(short_run.t, short_run.va, short_run.ia)
    decimated = _running(short_run)
    a = per_sample.thermal_limits(105.0)
    b = decimated.thermal_limits(105.0)
    assert a == b
    current, speed = decimated.operating_point
    measured_rms = np.sqrt(np.mean(short_run.ia[-1000:] ** 2))
    assert current == pytest.approx(measured_rms, rel=0.02)  # over ~1 s, not one sample
    assert speed == pytest.approx(short_run.truth[-1, 1], rel=0.01)


def test_thermal_limits_survive_restore(short_run: SyntheticRun) -> None:
    est = _running(short_run)
    resumed = DriveEstimator()
    resumed.restore(json.loads(json.dumps(est.snapshot())))
    assert resumed.thermal_limits(105.0) == est.thermal_limits(105.0)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("P", (np.eye(5) + np.triu(np.ones((5, 5)), 1)).tolist(), "P: not symmetric"),
        ("P", np.diag([-1.0, 1.0, 1.0, 1.0, 1.0]).tolist(), "P: not positive definite"),
        ("parameters", "0123456789abcdef", "parameters: snapshot was taken with other"),
        ("ambient_c", float("nan"), "ambient_c: nan degC is outside -60..100 degC"),
        ("bucket", "x", "snapshot: malformed"),
    ],
)
def test_restore_refuses_bad_snapshots_and_changes_nothing(
    short_run: SyntheticRun, field: str, value: object, message: str
) -> None:
    est = _running(short_run)
    snap = est.snapshot()
    snap[field] = value
    target = DriveEstimator()
    before = target.snapshot()
    with pytest.raises(ValueError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        target.restore(snap)
    assert target.snapshot() == before


def test_restore_refuses_nonfinite_carry(short_run: SyntheticRun) -> None:
    snap = _running(short_run).snapshot()
    snap["carry"][0] = float("nan")
    with pytest.raises(ValueError, match="^x, P, carry: snapshot holds non-finite values$"):
        DriveEstimator().restore(snap)


def test_restore_across_a_reconfiguration_when_asked(short_run: SyntheticRun) -> None:
    snap = _running(short_run).snapshot()
    other = DriveEstimator(MotorParameters(H=20_000.0))
    with pytest.raises(ValueError, match="^parameters:"):
        other.restore(snap)
    other.restore(snap, other_parameters=True)
    assert other.state[2] == snap["x"][2]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"ambient_c": float("nan")}, "ambient_c: nan degC is outside -60..100 degC"),
        ({"ambient_c": 150.0}, "ambient_c: 150.0 degC is outside -60..100 degC"),
        ({"initial_rise_k": float("inf")}, "initial_rise_k: not a finite number (inf)"),
        ({"initial_speed_rad_s": float("nan")}, "initial_speed_rad_s: not a finite number (nan)"),
    ],
)
def test_invalid_initial_values_are_refused(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(InvalidSamplesError) as err:
        DriveEstimator(**kwargs)  # type: ignore[arg-type]
    assert str(err.value) == message


def test_settings_refuse_infinite_noise() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError) as err:
        EstimatorSettings.model_validate_json('{"q_current_a2_per_s": "Infinity"}')
    assert err.value.errors()[0]["loc"] == ("q_current_a2_per_s",)


def test_all_clipped_is_not_observable(short_run: SyntheticRun) -> None:
    est = DriveEstimator(settings=EstimatorSettings(current_clip_a=0.5))
    out = est.process(short_run.t, short_run.va, short_run.ia, every_s=1.0)
    assert not np.any(out.observable[2:])


def test_changing_every_s_emits_no_spurious_row(short_run: SyntheticRun) -> None:
    est = DriveEstimator()
    est.process(short_run.t[:2500], short_run.va[:2500], short_run.ia[:2500], every_s=1.0)
    out = est.process(
        short_run.t[2500:4000], short_run.va[2500:4000], short_run.ia[2500:4000], every_s=0.25
    )
    np.testing.assert_allclose(out.t_s, [2.75, 3.0, 3.25, 3.5, 3.75, 4.0])


def test_samples_slower_than_max_step_are_flagged(short_run: SyntheticRun) -> None:
    est = DriveEstimator()
    est.process(short_run.t[::100], short_run.va[::100], short_run.ia[::100])
    assert est.sampling_warnings == [
        "samples every 0.1 s exceed max_step_s = 0.05 s: every step is bridged as a gap"
    ]
