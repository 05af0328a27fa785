"""Tests of the gateway sample CSV reader: values, format variants, bad rows, header errors."""

from __future__ import annotations

from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest

from dcmonitor import samples_csv
from dcmonitor.samples_csv import BadRow, Samples, SamplesCsvError, read_samples_csv


def write(tmp_path: Path, content: str | bytes, name: str = "samples.csv") -> Path:
    path = tmp_path / name
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    return path


def read(tmp_path: Path, content: str | bytes, **kwargs: int) -> Samples:
    return read_samples_csv(write(tmp_path, content), **kwargs)


def rows(samples: Samples) -> list[list[float]]:
    return np.column_stack([samples.t, samples.va, samples.ia]).tolist()


# --- values and format variants -------------------------------------------------------


def test_parses_exact_values(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n1234.567,187.25,7.7512\n1234.568,-187.5,0.0001\n")
    assert rows(s) == [[1234.567, 187.25, 7.7512], [1234.568, -187.5, 0.0001]]
    assert s.t.dtype == np.float64
    assert s.n_bad == 0
    assert s.bad_rows == []


def test_parses_every_number_form(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n12,-3.5,.5\n13, 1e-3 ,1.25E+02\n14,+2.,-0.25e1\n")
    assert rows(s) == [[12.0, -3.5, 0.5], [13.0, 0.001, 125.0], [14.0, 2.0, -2.5]]


def test_columns_in_any_order(tmp_path: Path) -> None:
    s = read(tmp_path, "ia,t,va\n3,1,2\n")
    assert (s.t.tolist(), s.va.tolist(), s.ia.tolist()) == ([1.0], [2.0], [3.0])


def test_ambient_c_column_is_read_when_present(tmp_path: Path) -> None:
    s = read(tmp_path, "t,ambient_c,va,ia\n1,21.5,2,3\n2,22.0,4,5\n")
    assert s.ambient_c is not None
    assert s.ambient_c.tolist() == [21.5, 22.0]
    assert rows(s) == [[1.0, 2.0, 3.0], [2.0, 4.0, 5.0]]


def test_ambient_c_is_none_when_absent(tmp_path: Path) -> None:
    assert read(tmp_path, "t,va,ia\n1,2,3\n").ambient_c is None


def test_crlf_line_ends(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\r\n1,2,3\r\n2,4,5\r\n")
    assert rows(s) == [[1.0, 2.0, 3.0], [2.0, 4.0, 5.0]]
    assert s.n_bad == 0


def test_utf8_bom_before_header(tmp_path: Path) -> None:
    s = read(tmp_path, b"\xef\xbb\xbft,va,ia\n1,2,3\n")
    assert rows(s) == [[1.0, 2.0, 3.0]]


def test_whitespace_around_header_names(tmp_path: Path) -> None:
    s = read(tmp_path, " t ,va\t, ia \r\n1,2,3\n")
    assert rows(s) == [[1.0, 2.0, 3.0]]


def test_missing_final_newline(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n1,2,3\n2,4,5")
    assert rows(s) == [[1.0, 2.0, 3.0], [2.0, 4.0, 5.0]]


def test_header_only_gives_empty_arrays(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n")
    assert (s.t.size, s.va.size, s.ia.size, s.n_bad) == (0, 0, 0, 0)


def test_blank_lines_are_ignored_but_keep_line_numbers(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n\n1,2,3\n   \n\t\r\n2,x,5\n\n3,4,5\n")
    assert rows(s) == [[1.0, 2.0, 3.0], [3.0, 4.0, 5.0]]
    assert [(b.line, b.column) for b in s.bad_rows] == [(6, "va")]


# --- bad rows ---------------------------------------------------------------------------


def test_not_a_number_is_a_bad_row(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n1,2,3\n2,abc,5\n3,4,5\n")
    assert s.bad_rows == [BadRow(line=3, column="va", text="2,abc,5", reason="not a number")]
    assert s.n_bad == 1
    assert s.t.tolist() == [1.0, 3.0]


@pytest.mark.parametrize("field", ["", " ", ".", "-", "1e", "1e+", "1.2.3", "1 2", "0x10", ".nan"])
def test_malformed_numbers_are_not_numbers(tmp_path: Path, field: str) -> None:
    s = read(tmp_path, f"t,va,ia\n1,2,{field}\n")
    assert s.bad_rows == [BadRow(2, "ia", f"1,2,{field}", "not a number")]


def test_first_bad_field_of_a_row_is_reported(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n1,x,nan\n")
    assert s.bad_rows == [BadRow(line=2, column="va", text="1,x,nan", reason="not a number")]


@pytest.mark.parametrize("field", ["nan", "NaN", "inf", "-inf", "+Infinity", "1e400", "-2e308"])
def test_non_finite_value_is_a_bad_row(tmp_path: Path, field: str) -> None:
    s = read(tmp_path, f"t,va,ia\n1,{field},3\n2,4,5\n")
    assert s.bad_rows == [BadRow(line=2, column="va", text=f"1,{field},3", reason="not finite")]
    assert s.t.tolist() == [2.0]


def test_too_few_fields_is_a_bad_row(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n1,2\n2,4,5\n")
    assert s.bad_rows == [BadRow(line=2, column="", text="1,2", reason="expected 3 fields, got 2")]


def test_too_many_fields_is_a_bad_row(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n1,2,3,\n2,4,5\n")
    assert s.bad_rows == [
        BadRow(line=2, column="", text="1,2,3,", reason="expected 3 fields, got 4")
    ]


def test_repeated_t_is_a_bad_row(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n1.5,2,3\n1.5,4,5\n")
    assert s.bad_rows == [
        BadRow(line=3, column="t", text="1.5,4,5", reason="t not greater than previous t (1.5 s)")
    ]
    assert s.t.tolist() == [1.5]


def test_decreasing_t_is_a_bad_row(tmp_path: Path) -> None:
    # 1 is not after the row before the last good one (1), so it is a step back, not an outlier.
    s = read(tmp_path, "t,va,ia\n1,2,3\n2,2,3\n1,4,5\n3,6,7\n")
    assert s.bad_rows == [
        BadRow(line=4, column="t", text="1,4,5", reason="t not greater than previous t (2.0 s)")
    ]
    assert s.t.tolist() == [1.0, 2.0, 3.0]


def test_t_order_is_checked_against_the_previous_good_row(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n1,2,3\n5,nan,3\n3,4,5\n")
    assert s.t.tolist() == [1.0, 3.0]
    assert [b.line for b in s.bad_rows] == [3]


def t_rows(ts: list[float]) -> str:
    """A t,va,ia file with these t values; va is the row's line number, ia is 1."""
    return "t,va,ia\n" + "".join(f"{t!r},{line},1\n" for line, t in enumerate(ts, start=2))


def out_of_order(line: int, t: float) -> BadRow:
    return BadRow(line, "t", f"{t!r},{line},1", f"t out of order with its neighbours ({t!r} s)")


def test_single_forward_outlier_is_the_only_bad_row(tmp_path: Path) -> None:
    ts = [k / 1000 for k in range(1, 201)]
    ts[100] = 1000.0  # line 102; lines 103, 104, ... are in order with line 101
    s = read(tmp_path, t_rows(ts))
    assert s.bad_rows == [out_of_order(102, 1000.0)]
    assert s.n_bad == 1
    assert s.t.tolist() == ts[:100] + ts[101:]
    assert s.va.tolist() == [line for line in range(2, 202) if line != 102]


def test_first_row_forward_outlier_is_retracted(tmp_path: Path) -> None:
    # No row before it: a first row larger than the second is taken as the outlier.
    s = read(tmp_path, t_rows([1000.0, 0.001, 0.002, 0.003]))
    assert s.bad_rows == [out_of_order(2, 1000.0)]
    assert s.t.tolist() == [0.001, 0.002, 0.003]


def test_first_row_equal_to_the_second_is_kept(tmp_path: Path) -> None:
    s = read(tmp_path, t_rows([5.0, 5.0, 6.0]))
    assert s.bad_rows == [
        BadRow(3, "t", "5.0,3,1", "t not greater than previous t (5.0 s)"),
    ]
    assert s.t.tolist() == [5.0, 6.0]


def test_repeated_t_after_a_good_row_is_not_an_outlier(tmp_path: Path) -> None:
    # t_prev < t == t_last: a repeated stamp, the later row is bad as before.
    s = read(tmp_path, t_rows([1.0, 2.0, 2.0, 3.0]))
    assert s.bad_rows == [BadRow(4, "t", "2.0,4,1", "t not greater than previous t (2.0 s)")]
    assert s.t.tolist() == [1.0, 2.0, 3.0]


def test_two_decreasing_forward_outliers_are_both_retracted(tmp_path: Path) -> None:
    s = read(tmp_path, t_rows([0.1, 0.2, 1000.0, 999.0, 0.3, 0.4]))
    assert s.bad_rows == [out_of_order(4, 1000.0), out_of_order(5, 999.0)]
    assert s.t.tolist() == [0.1, 0.2, 0.3, 0.4]


def test_two_increasing_forward_outliers_are_not_recognised(tmp_path: Path) -> None:
    # Documented limit: only the last accepted row can be retracted, so after 1000 and 1001
    # both stay and every later row is a step back (as before the retraction rule).
    s = read(tmp_path, t_rows([0.1, 0.2, 1000.0, 1001.0, 0.3, 0.4]))
    assert s.bad_rows == [
        BadRow(6, "t", "0.3,6,1", "t not greater than previous t (1001.0 s)"),
        BadRow(7, "t", "0.4,7,1", "t not greater than previous t (1001.0 s)"),
    ]
    assert s.t.tolist() == [0.1, 0.2, 1000.0, 1001.0]


def test_genuine_step_back_is_still_reported_as_before(tmp_path: Path) -> None:
    ts = [0.100, 0.101, 0.102, 0.050, 0.103, 0.104]  # 0.050 is before 0.101 too
    s = read(tmp_path, t_rows(ts))
    assert s.bad_rows == [
        BadRow(5, "t", "0.05,5,1", "t not greater than previous t (0.102 s)"),
    ]
    assert s.t.tolist() == [0.100, 0.101, 0.102, 0.103, 0.104]


def test_step_back_reason_keeps_the_t_of_a_row_retracted_later(tmp_path: Path) -> None:
    # Line 4 is a step back from 2.0; line 5 then retracts the 2.0 row (1 < 1.8 < 2).
    s = read(tmp_path, t_rows([1.0, 2.0, 0.5, 1.8, 3.0]))
    assert s.bad_rows == [
        out_of_order(3, 2.0),
        BadRow(4, "t", "0.5,4,1", "t not greater than previous t (2.0 s)"),
    ]
    assert s.t.tolist() == [1.0, 1.8, 3.0]


def test_retracted_row_is_sorted_before_later_bad_rows(tmp_path: Path) -> None:
    text = "t,va,ia\n0.1,1,1\n0.2,1,1\n1000,1,1\n0.25,x,1\n0.26,1\n0.05,1,1\n0.3,1,1\n"
    s = read(tmp_path, text)
    assert [(b.line, b.reason) for b in s.bad_rows] == [
        (4, "t out of order with its neighbours (1000.0 s)"),
        (5, "not a number"),
        (6, "expected 3 fields, got 2"),
        (7, "t not greater than previous t (1000.0 s)"),
    ]
    assert s.n_bad == 4
    assert s.t.tolist() == [0.1, 0.2, 0.3]


@pytest.mark.parametrize("max_reported", [0, 1, 2, 3])
def test_retracted_row_counts_among_the_first_reported(tmp_path: Path, max_reported: int) -> None:
    text = "t,va,ia\n0.1,1,1\n0.2,1,1\n1000,1,1\n0.25,x,1\n0.26,1\n0.3,1,1\n0.4,y,1\n"
    s = read(tmp_path, text, max_reported=max_reported)
    assert [b.line for b in s.bad_rows] == [4, 5, 6, 8][:max_reported]
    assert s.n_bad == 4


def test_retraction_across_chunk_boundaries(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ts = [k / 1000 for k in range(1, 61)]
    ts[0] = 5.0  # first-row outlier
    ts[20] = 1000.0  # single outlier
    ts[40], ts[41] = 900.0, 800.0  # decreasing pair
    ts[50] = 0.001  # a step back
    # A bad row (line 23) between the outlier (line 22) and the row that retracts it (line 24).
    text = t_rows(ts).replace("\n0.022,", "\n0.022,x,1\n0.022,")
    whole = read(tmp_path, text, max_reported=1000)
    assert [b.line for b in whole.bad_rows] == [2, 22, 23, 43, 44, 53]
    out, back = "t out of order with its neighbours", "t not greater than previous t"
    reasons = [b.reason.split(" (")[0] for b in whole.bad_rows]
    assert reasons == [out, out, "not a number", out, out, back]
    assert whole.t.size == 61 - 6
    for chunk in (1, 5, 17, 64):
        monkeypatch.setattr(samples_csv, "CHUNK_BYTES", chunk)
        chunked = read(tmp_path, text, max_reported=1000)
        assert rows(chunked) == rows(whole)
        assert chunked.bad_rows == whole.bad_rows
        assert chunked.n_bad == whole.n_bad == 6


def test_bad_row_text_is_truncated_to_80_characters(tmp_path: Path) -> None:
    line = "1,2," + "9" * 100 + "x"
    s = read(tmp_path, f"t,va,ia\n{line}\n")
    assert s.bad_rows[0].text == line[:80]


def test_bad_row_text_has_no_carriage_return(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\r\n1,2,y\r\n")
    assert s.bad_rows == [BadRow(line=2, column="ia", text="1,2,y", reason="not a number")]


def test_all_bad_rows_are_counted_but_only_max_reported_described(tmp_path: Path) -> None:
    body = "".join(f"{k},2,3\n" if k % 2 else f"{k},x,3\n" for k in range(500))
    s = read(tmp_path, "t,va,ia\n" + body, max_reported=100)
    assert s.n_bad == 250
    assert len(s.bad_rows) == 100
    assert [b.line for b in s.bad_rows] == list(range(2, 202, 2))
    assert s.t.size == 250


def test_max_reported_zero_still_counts(tmp_path: Path) -> None:
    s = read(tmp_path, "t,va,ia\n1,x,3\n2,y,3\n", max_reported=0)
    assert (s.n_bad, s.bad_rows) == (2, [])


def test_negative_max_reported_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"^max_reported: must be >= 0$"):
        read(tmp_path, "t,va,ia\n", max_reported=-1)


def test_small_chunks_give_the_same_result(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    text = "t,va,ia\n" + "".join(
        f"{k % 7},{k},x\n" if k % 5 == 0 else f"{k * 0.5},{k},{-k}\r\n\n" for k in range(1, 200)
    )
    whole = read(tmp_path, text, max_reported=1000)
    monkeypatch.setattr(samples_csv, "CHUNK_BYTES", 5)
    chunked = read(tmp_path, text, max_reported=1000)
    assert rows(chunked) == rows(whole)
    assert chunked.bad_rows == whole.bad_rows
    assert whole.n_bad == 39


# --- header and file errors -------------------------------------------------------------


@pytest.mark.parametrize(
    ("header", "message"),
    [
        ("t,va", "header: missing column 'ia'"),
        ("t", "header: missing columns 'va', 'ia'"),
        ("t,va,ia,foo", "header: unknown column 'foo'"),
        ("foo,t,va,ia,bar", "header: unknown columns 'foo', 'bar'"),
        ("t,va,ia,", "header: unknown column ''"),
        ("T,va,ia", "header: unknown column 'T'"),
        ("t,va,va,ia", "header: duplicate column 'va'"),
        ("  ", "header: first line is blank"),
    ],
)
def test_bad_header_is_refused(tmp_path: Path, header: str, message: str) -> None:
    with pytest.raises(SamplesCsvError) as info:
        read(tmp_path, header + "\n1,2,3\n")
    assert str(info.value) == message


def test_empty_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SamplesCsvError, match=r"^header: file is empty$"):
        read(tmp_path, b"")


def test_header_not_utf8_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SamplesCsvError, match=r"^header: not valid UTF-8$"):
        read(tmp_path, b"t,va,ia\xff\n1,2,3\n")


def test_missing_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "absent.csv"
    with pytest.raises(SamplesCsvError) as info:
        read_samples_csv(path)
    assert str(info.value) == f"cannot read {str(path)!r}: No such file or directory"
    assert isinstance(info.value, ValueError)


def test_directory_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SamplesCsvError) as info:
        read_samples_csv(tmp_path)
    assert str(info.value) == f"cannot read {str(tmp_path)!r}: Is a directory"


# --- progress ---------------------------------------------------------------------------


def test_progress_ends_with_total(tmp_path: Path) -> None:
    path = write(tmp_path, "t,va,ia\n1,2,3\n2,4,5\n")
    calls: list[tuple[int, int]] = []
    read_samples_csv(path, progress=lambda done, total: calls.append((done, total)))
    size = path.stat().st_size
    assert calls == [(size, size)]


def test_progress_is_called_after_each_chunk_at_line_ends(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    text = "t,va,ia\n" + "".join(f"{k},1.5,2.5\n" for k in range(100))
    path = write(tmp_path, text)
    monkeypatch.setattr(samples_csv, "CHUNK_BYTES", 64)
    calls: list[tuple[int, int]] = []
    read_samples_csv(path, progress=lambda done, total: calls.append((done, total)))
    done = [d for d, _ in calls]
    assert len(calls) > 10
    assert done == sorted(set(done))
    assert calls[-1] == (len(text), len(text))
    assert all(text[d - 1] == "\n" for d in done)


# --- agreement with Python's float() ----------------------------------------------------


def _exact_path(text: str) -> bool:
    """True when the parser's mantissa < 2**53 and |exponent| <= 22 (one rounding)."""
    digits = Decimal(text).as_tuple()
    exponent = digits.exponent
    assert isinstance(exponent, int)
    return int("".join(map(str, digits.digits))) < 2**53 and -22 <= exponent <= 22


def test_values_agree_with_python_float(tmp_path: Path) -> None:
    rng = np.random.default_rng(20240607)
    n = 100_000
    wide = 10.0 ** rng.uniform(-10.0, 10.0, n) * rng.choice([-1.0, 1.0], n)
    values = np.where(rng.random(n) < 0.5, wide, rng.uniform(-1000.0, 1000.0, n)).tolist()
    formats = [repr, "{:.6f}".format, "{:.3e}".format, "{:g}".format]
    texts = [formats[k % 4](v) for k, v in enumerate(values)]
    body = "".join(f"{k},{text},{text}\n" for k, text in enumerate(texts))
    s = read(tmp_path, "t,va,ia\n" + body)
    expected = np.array([float(text) for text in texts])
    exact = np.array([_exact_path(text) for text in texts])
    assert s.n_bad == 0
    assert exact.sum() > 0.85 * n
    np.testing.assert_array_equal(s.va[exact], expected[exact])
    # The documented fallback bound: at most 2 ulp (1 ulp when |exponent| <= 22).
    ulps = np.abs(s.va[~exact] - expected[~exact]) / np.spacing(np.abs(expected[~exact]))
    assert ulps.max() <= 2.0
    np.testing.assert_array_equal(s.ia, s.va)
