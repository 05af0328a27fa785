"""The external plants through the accuracy study: a validation slice and a short GEM run.

The validation runs are read in place from ``$DCMONITOR_VALIDATION_DIR`` (default
``../shared/validation`` beside the repository, which CI has); a missing folder is an
error that says where it looked, never a skip. ``make accuracy`` runs them whole.
"""

from pathlib import Path

import numpy as np
import pytest

from benchmarks.external import study, validation
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters

SLICE_S = 1500.0  # 25 min: the temperature counts from 20 min


@pytest.fixture(scope="module")
def nochoke() -> study.Run:
    return study.validation_run("thyristor-heating-nochoke", duration_s=SLICE_S)


@pytest.fixture(scope="module")
def nochoke_scores(nochoke: study.Run) -> dict[str, study.Score]:
    return {s.method: s for s in study.evaluate(nochoke)}


def test_a_missing_validation_folder_is_an_error_naming_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(validation.ENV, str(tmp_path / "nowhere"))
    with pytest.raises(validation.ValidationDataMissing, match="nowhere/index.json"):
        validation.load("thyristor-heating-nochoke")


def test_a_slice_is_the_runs_first_seconds_as_interval_means(nochoke: study.Run) -> None:
    assert nochoke.t_s[0] == pytest.approx(1e-3)  # sample 0 (instantaneous) is left out
    assert np.allclose(np.diff(nochoke.t_s), 1e-3)
    assert nochoke.t_s[-1] == pytest.approx(SLICE_S)
    assert nochoke.truth_t_s[-1] <= SLICE_S
    codes = nochoke.va_v / validation.VOLTS_PER_CODE
    np.testing.assert_array_equal(codes, np.round(codes))


def test_the_study_repeats_exactly(nochoke: study.Run,
                                   nochoke_scores: dict[str, study.Score]) -> None:  # fmt: skip
    again = {s.method: s for s in study.evaluate(nochoke)}
    assert again == nochoke_scores


def test_without_a_choke_the_zero_current_intervals_give_temperature_and_speed(
    nochoke: study.Run, nochoke_scores: dict[str, study.Score]
) -> None:
    # The ADC is locked to the mains: the ripple alone reads the winding some 20 K off by
    # 200 min. The blocked intervals' EMF and the DC resistance between them do not alias.
    nominal = nochoke_scores[study.PRODUCT]
    assert nominal.resets == 0 and nominal.flagged == 0.0
    assert nominal.temp_rms_k < 1.0  # K
    assert nominal.speed_rms_pct < 0.5
    assert nominal.coverage >= 0.9
    ripple_only = EstimatorSettings(current_clip_a=study.CLIP_A, zero_current_readings=False)
    rows, _ = study._estimate(nochoke, MotorParameters(), ripple_only)
    without = study.score(nochoke, "ripple only", rows, 0)
    assert without.temp_rms_k > 3.0 * nominal.temp_rms_k
    assert without.speed_rms_pct > 2.0 * nominal.speed_rms_pct


def test_every_score_has_its_nis_and_no_reset(nochoke_scores: dict[str, study.Score]) -> None:
    for s in nochoke_scores.values():
        assert 0.0 < s.nis_mean < 1.0  # the noise settings are conservative, not tight
        assert s.resets == 0
    text = study.table(list(nochoke_scores.values()))
    assert f"| validation: thyristor-heating-nochoke | {study.PRODUCT} |" in text
    assert "mean NIS" in text and "resets" in text


@pytest.fixture(scope="module")
def gem_switching(tmp_path_factory: pytest.TempPathFactory) -> study.Run:
    # 25 s: start from rest to 86 rad/s, the first Coulomb load step (1 N*m at 20 s).
    return study.gem("switching", True, duration_s=25.0,
                     cache_dir=tmp_path_factory.mktemp("gem"))  # fmt: skip


def test_gem_switching_never_freezes_and_stays_near_its_constant_temperature(
    gem_switching: study.Run,
) -> None:
    rows, resets = study._estimate(
        gem_switching, MotorParameters(), EstimatorSettings(current_clip_a=study.CLIP_A)
    )
    s = study.score(gem_switching, "default", rows, resets)
    assert resets == 0  # every sample is used: the filter never freezes
    assert s.flagged == 0.0
    assert s.temp_max_k < 3.0  # K: GEM holds the winding at a constant temperature
    assert s.speed_rms_pct < 1.0
    assert np.all(np.abs(np.diff(rows.omega_rad_s)) > 0.0)  # it moves: not a frozen state
