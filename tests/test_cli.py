"""`dcmonitor simulate` and `dcmonitor replay`, end to end through files."""

import csv
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dcmonitor.cli import main
from dcmonitor.replay import COLUMNS
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S
from dcmonitor.simulation.simulator import TRUTH_COLUMNS


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    args = ["simulate", "ripple-heating", "--duration", "0.5", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    return out


def _read(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path) as f:
        header = f.readline().strip().split(",")
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def test_simulate_writes_samples_and_truth(simulated: Path) -> None:
    header, samples = _read(simulated / "samples.csv")
    assert header == ["t", "va", "ia"]
    assert samples.shape == (30_000, 3)
    np.testing.assert_allclose(samples[:3, 0], [0.001, 0.002, 0.003])
    header, truth = _read(simulated / "truth.csv")
    assert header[:3] == ["t", "omega", "theta_w"]
    assert header == list(TRUTH_COLUMNS)
    np.testing.assert_allclose(truth[:, 0], np.arange(1.0, 31.0))


def test_simulate_thyristor_scenario(tmp_path: Path) -> None:
    args = [
        "simulate",
        "paper-heating",
        "--duration",
        "0.25",
        "--seed",
        "3",
        "--out",
        str(tmp_path),
    ]
    assert main([*args, "--no-progress"]) == 0
    _, samples = _read(tmp_path / "samples.csv")
    header, truth = _read(tmp_path / "truth.csv")
    assert samples.shape == (15_000, 3)
    assert truth.shape == (15, len(TRUTH_COLUMNS))
    omega = truth[:, header.index("omega")]
    assert 0.0 < omega[0] < omega[-1] < 90.0  # accelerating towards 86 rad/s


def test_simulate_unknown_scenario_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as err:
        main(["simulate", "nope", "--out", str(tmp_path)])
    assert err.value.code == 2


def test_replay_estimates_speed_every_second(simulated: Path, tmp_path: Path) -> None:
    out = tmp_path / "est.csv"
    assert main(["replay", str(simulated / "samples.csv"), "--out", str(out), "--no-progress"]) == 0
    header, rows = _read(out)
    assert header[:3] == ["t", "omega", "theta"]
    assert header == [name for name, _ in COLUMNS]
    for required in ("ia_hat", "temperature_c", "i_continuous_a", "observable",
                     "temperature_sd_k"):  # fmt: skip
        assert required in header
    np.testing.assert_allclose(rows[:, 0], np.arange(1.0, 31.0))
    _, truth = _read(simulated / "truth.csv")
    speed_error = rows[10:, 1] / truth[10:, 1] - 1.0
    assert np.max(np.abs(speed_error)) < 0.005
    col = header.index("temperature_c")
    np.testing.assert_allclose(rows[:, col], 20.0 + rows[:, 2])
    assert np.all(rows[:, header.index("observable")] == 1.0)
    sd = rows[:, header.index("temperature_sd_k")]
    assert np.all(sd > 0.0) and np.all(np.diff(sd) < 0.0)  # K: shrinks while current flows
    assert sd[0] < 16.0  # K: the initial hypot(10 K, 12.5 K of the datasheet's 5 % on Ra0)


def test_replay_help_lists_the_columns_with_their_units(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit):
        main(["replay", "--help"])
    out = capsys.readouterr().out
    assert "  temperature_sd_k: K, standard deviation of the armature temperature estimate" in out


def test_replay_every_and_ambient_column(simulated: Path, tmp_path: Path) -> None:
    src = tmp_path / "with_ambient.csv"
    data = np.loadtxt(simulated / "samples.csv", delimiter=",", skiprows=1)[:10_000]
    ambient = np.where(data[:, 0] <= 5.0, 20.0, 30.0)
    with open(src, "w") as f:
        f.write("t,va,ia,ambient_c\n")
        np.savetxt(f, np.column_stack([data, ambient]), fmt="%.6f,%.4f,%.5f,%.1f")
    out = tmp_path / "est.csv"
    assert main(["replay", str(src), "--every", "2.5", "--out", str(out), "--no-progress"]) == 0
    header, rows = _read(out)
    np.testing.assert_allclose(rows[:, 0], [2.5, 5.0, 7.5, 10.0])
    np.testing.assert_array_equal(rows[:, header.index("ambient_c")], [20.0, 20.0, 30.0, 30.0])


def test_replay_refuses_bad_rows_naming_their_lines(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "bad.csv"
    src.write_text("t,va,ia\n0.001,10,1\n0.002,x,1\n0.003,10,1\n0.004,10,nan\n")
    out = tmp_path / "est.csv"
    assert main(["replay", str(src), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{src}:3: va: not a number: 0.002,x,1" in err
    assert f"{src}:5: ia: not finite: 0.004,10,nan" in err
    assert f"dcmonitor replay: {src}: 2 bad rows; fix them or pass --skip-bad-rows" in err
    assert not out.exists()


def test_replay_can_skip_bad_rows_but_still_lists_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "bad.csv"
    rows = "".join(f"{k / 1000:.3f},10,1\n" for k in range(1, 2001))
    src.write_text("t,va,ia\n" + rows + "2.001,10,\n")
    out = tmp_path / "est.csv"
    assert main(["replay", str(src), "--skip-bad-rows", "--out", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert f"{src}:2002: ia: not a number: 2.001,10," in err
    assert f"{src}: skipped 1 bad rows (listed above)" in err
    _, est = _read(out)
    np.testing.assert_allclose(est[:, 0], [1.0, 2.0])


def test_replay_refuses_invalid_motor_naming_the_field(
    simulated: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    motor = tmp_path / "motor.json"
    motor.write_text('{"Ra0": -3.43, "H": 18000}')
    args = ["replay", str(simulated / "samples.csv"), "--motor", str(motor), "--no-progress"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"dcmonitor replay: --motor {motor}: Ra0: Input should be greater than 0" in err


def test_replay_with_motor_file(simulated: Path, tmp_path: Path) -> None:
    # A motor configured with a 5 % lower cold resistance reads the winding hotter (~12 K
    # once converged; the default temperature noise converges over minutes).
    motor = tmp_path / "motor.json"
    motor.write_text('{"Ra0": 3.2585}')
    out, ref = tmp_path / "est.csv", tmp_path / "ref.csv"
    src = str(simulated / "samples.csv")
    assert main(["replay", src, "--motor", str(motor), "--out", str(out), "--no-progress"]) == 0
    assert main(["replay", src, "--out", str(ref), "--no-progress"]) == 0
    header, rows = _read(out)
    _, base = _read(ref)
    assert rows.shape == (30, len(COLUMNS))
    theta = header.index("theta")
    diff = rows[:, theta] - base[:, theta]
    assert diff[-1] > 2.0
    assert np.all(np.diff(diff[5:]) > 0.0)


def test_replay_keeps_epoch_time_stamps(tmp_path: Path) -> None:
    src = tmp_path / "epoch.csv"
    t0 = RECENT_EPOCH_S
    rows = "".join(f"{t0 + k / 1000:.3f},10,1\n" for k in range(1, 2001))
    src.write_text("t,va,ia\n" + rows)
    out = tmp_path / "est.csv"
    assert main(["replay", str(src), "--every", "0.25", "--out", str(out), "--no-progress"]) == 0
    with open(out) as f:
        stamps = [line.split(",")[0] for line in f.readlines()[1:3]]
    assert stamps == [f"{t0 + 0.25:.6f}", f"{t0 + 0.5:.6f}"]  # epoch s kept, not shifted


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--theta-max-k", "0"], "--theta-max-k: must be a finite rise > 0 K (got 0.0)"),
        (["--every", "inf"], "--every: must be a finite number of seconds > 0 (got inf)"),
        (["--ambient-c", "nan"], "ambient_c: nan degC is outside -60..100 degC"),
    ],
)
def test_replay_refuses_bad_arguments(
    simulated: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    assert main(["replay", str(simulated / "samples.csv"), *extra, "--no-progress"]) == 2
    assert message in capsys.readouterr().err


def test_replay_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path / "nope.csv"), "--no-progress"]) == 2
    assert "No such file or directory" in capsys.readouterr().err


def test_console_script_is_installed_in_the_venv(simulated: Path, tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / "dcmonitor"
    assert exe.exists(), "pip install -e . puts `dcmonitor` next to the interpreter"
    out = tmp_path / "est.csv"
    proc = subprocess.run(
        [str(exe), "replay", str(simulated / "samples.csv"), "--out", str(out), "--every", "10"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    with open(out) as f:
        rows = list(csv.reader(f))
    assert rows[0][:3] == ["t", "omega", "theta"]
    assert [float(r[0]) for r in rows[1:]] == [10.0, 20.0, 30.0]


def test_replay_cold_start_calibrates_the_resistance(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_dir = tmp_path / "sim"
    args = ["simulate", "parameter-mismatch", "--duration", "5", "--out", str(out_dir)]
    assert main([*args, "--no-progress"]) == 0
    src = str(out_dir / "samples.csv")
    assert (
        main(["replay", src, "--cold-start", "--out", str(tmp_path / "e.csv"), "--no-progress"])
        == 0
    )
    err = capsys.readouterr().err
    # The plant's Ra0 is 6 % up (ke 3 %): read so, and weighed with the datasheet's 5 %.
    assert re.search(r"cold start: Ra0 calibrated x 1\.0[56]\d\d .*the window read x 1\.06", err)


def test_replay_cold_start_needs_running(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "idle.csv"
    src.write_text("t,va,ia\n" + "".join(f"{k / 1000:.3f},0,0\n" for k in range(1, 5001)))
    assert main(["replay", str(src), "--cold-start", "--no-progress"]) == 2
    assert "--cold-start: window_s: 0 s of observed running" in capsys.readouterr().err
