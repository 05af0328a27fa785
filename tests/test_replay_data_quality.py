"""The replay's implausible_fraction column, through the engine and the command line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dcmonitor.cli import main
from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.replay import COLUMNS, replay
from dcmonitor.simulation.ripple_plant import SyntheticRun
from dcmonitor.simulation.sensor_faults import SensorFault, inject


def test_the_column_is_the_estimators_flagged_fraction(short_run: SyntheticRun) -> None:
    va, ia = inject(short_run.t, short_run.va, short_run.ia, SensorFault("sign_swap", 4.0, 7.0))
    res = replay(short_run.t, va, ia, chunk_rows=777)
    direct = DriveEstimator().process(short_run.t, va, ia, every_s=1.0)
    frac = res.columns["implausible_fraction"]
    np.testing.assert_array_equal(frac, direct.flagged_fraction)
    # Rows (k, k+1] s: held from the fault at 4 s, flagged a second later, cleared after 7 s.
    assert np.all(frac[:5] == 0.0) and np.all(frac[6:8] == 1.0) and frac[-1] == 0.0
    assert res.episodes == 1 and res.implausible == pytest.approx(1000 * frac.sum(), abs=1)
    healthy = replay(short_run.t, short_run.va, short_run.ia)
    assert np.all(healthy.columns["implausible_fraction"] == 0.0) and healthy.episodes == 0


def test_the_cli_writes_the_column_and_warns(
    short_run: SyntheticRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert dict(COLUMNS)["implausible_fraction"].startswith("1, fraction of the interval's")
    va, ia = inject(short_run.t, short_run.va, short_run.ia, SensorFault("frozen", 4.0, 7.0))
    src, out = tmp_path / "samples.csv", tmp_path / "estimates.csv"
    np.savetxt(src, np.column_stack([short_run.t, va, ia]), delimiter=",", header="t,va,ia",
               comments="", fmt="%.10g")  # fmt: skip
    assert main(["replay", str(src), "--out", str(out), "--no-progress"]) == 0
    header, *rows = out.read_text().splitlines()
    names = header.split(",")
    assert names[-1] == "implausible_fraction" and len(rows) == 10
    frac = [float(r.split(",")[-1]) for r in rows]
    assert frac[:5] == [0.0] * 5 and frac[6:8] == [1.0, 1.0] and frac[-1] == 0.0
    err = capsys.readouterr().err
    assert "flagged implausible and held as a prediction" in err
    with pytest.raises(SystemExit):
        main(["replay", "--help"])
    assert "implausible_fraction" in capsys.readouterr().out
