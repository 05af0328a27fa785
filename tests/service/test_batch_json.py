"""The direct JSON read of a batch (``batch_json``) against the API schema's.

Whatever the direct read takes must be the batch pydantic reads, bit for bit; whatever
it does not take goes to the schema, so refusals keep their wording."""

from __future__ import annotations

import json
import math
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from dcmonitor.service.batch import _MANY, _ONE, Batch, parse_many, parse_one
from dcmonitor.service.batch_json import _POW10, read_many, read_one, scan_one

T0 = time.time() - 60.0


def by_schema(body: bytes | str) -> Batch:
    return Batch.of(_ONE.validate_json(body))


def words(e: ValidationError) -> tuple[object, str]:
    """What a 422 says of ``e`` (its errors without the input, which may be NaN)."""
    return e.errors(include_context=False, include_input=False), str(e)


def same(a: Batch, b: Batch) -> None:
    assert (a.seq, a.t0, a.dt, a.drive_id) == (b.seq, b.t0, b.dt, b.drive_id)
    assert a.va.dtype == b.va.dtype == np.float64
    assert a.va.tobytes() == b.va.tobytes() and a.ia.tobytes() == b.ia.tobytes()


def body(va: str, ia: str = "[1.5]", head: str | None = None) -> bytes:
    head = head or f'"seq":3,"t0":{T0!r},"dt":0.001'
    return ("{" + head + ',"va":' + va + ',"ia":' + ia + "}").encode()


#: Numbers as gateways write them: fixed decimals, %g, exponents, integers, padding.
FORMATS = [lambda x: f"{x:.4f}", lambda x: f"{x:.1f}", lambda x: f"{x:.6g}", lambda x: f"{x:.3e}",
           lambda x: f"{x:.9E}", lambda x: str(round(x)), lambda x: f"{x:.12g}",
           lambda x: f"{x:.15g}", lambda x: f" {x:.2f} "]  # fmt: skip
values = st.floats(min_value=-1e5, max_value=1e5, allow_nan=False, allow_infinity=False)
#: Signals of a drive: zero, or between a microvolt (microampere) and the schema's bound.
signals = values.filter(lambda x: x == 0.0 or abs(x) >= 1e-6)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(signals, st.sampled_from(range(len(FORMATS)))), min_size=1,
                max_size=40))  # fmt: skip
def test_every_number_a_gateway_writes_reads_as_the_schema_reads_it(items) -> None:
    texts = [FORMATS[k](x) for x, k in items]
    if any(abs(float(t)) > 1e5 for t in texts):  # rounding up past the bound: refused
        return
    arr = "[" + ",".join(texts) + "]"
    b = body(arr, arr)
    assert read_one(b) is not None, arr  # at most 15 digits: read directly
    same(parse_one(b), by_schema(b))
    assert read_one(b.decode()) is not None  # a WebSocket's text frame


@settings(max_examples=200, deadline=None)
@given(st.lists(values, min_size=1, max_size=20))
def test_seventeen_digit_reprs_are_read_by_the_schema_identically(xs) -> None:
    arr = json.dumps(xs)
    b = body(arr, arr)
    same(parse_one(b), by_schema(b))


@pytest.mark.parametrize("arr", [
    "[0]", "[0.0]", "[-0.0]", "[1E5]", "[1e+2]", "[-1e-2]", "[0.000001]", "[100000]",
    "[-100000.0]", "[1.5e-300]", "[123456789012345]", "[1234567890123456]", "[1e22]",
    "[1e23]", "[4.9e-324]", "[ 1 , 2 ,3 ]", "[\n1.25\t]", "[9007199254740993]",
    "[0.1,0.2,0.30000000000000004]", "[-0]", '["1.5"]', "[true]", "[1.0000000000000002]",
    "[99999.99999999999]", "[1e-7]", "[00.5e0]",
])  # fmt: skip
def test_edge_numbers_read_as_the_schema_reads_them(arr: str) -> None:
    b = body(arr, arr)
    try:
        expected = by_schema(b)
    except ValidationError as e:
        with pytest.raises(ValidationError) as got:
            parse_one(b)
        assert words(got.value) == words(e)
        assert read_one(b) is None
        return
    same(parse_one(b), expected)


def test_minus_zero_keeps_its_sign_as_the_schema_does() -> None:
    got = parse_one(body("[-0.0, 0.0]", "[1, 2]"))
    assert math.copysign(1.0, got.va[0]) == -1.0 and math.copysign(1.0, got.va[1]) == 1.0
    # "-0" is an integer to JSON, so 0.0 to the schema.
    assert read_one(body("[-0]", "[1]")) is not None
    assert read_one(body("[-0.0,-0e0,-0.000]", "[1,2,3]")) is not None
    assert math.copysign(1.0, parse_one(body("[-0]", "[1]")).va[0]) == 1.0


BAD = [
    body("[]", "[]"), body("[1,2]", "[1]"), body("[1,]"), body("[1 2]"), body("[.5]"),
    body("[1.]"), body("[+1]"), body("[01]"), body("[NaN]"), body("[Infinity]"),
    body("[1e999]"), body("[100000.1]"), body("[-1e6]"), body("[1e]"), body("[1e+]"),
    body("null"), body("{}"), body("[[1]]"), body("1"), body("[1]", "[1.5]]"),
    body("[1]", head='"seq":-1,"t0":1000,"dt":0.001'),
    body("[1]", head=f'"seq":{2**63},"t0":1000,"dt":0.001'),
    body("[1]", head='"seq":1,"t0":0,"dt":0.001'),
    body("[1]", head='"seq":1,"t0":1e11,"dt":0.001'),
    body("[1]", head='"seq":1,"t0":1000,"dt":0'),
    body("[1]", head='"seq":1,"t0":1000,"dt":1.5'),
    body("[1]", head='"seq":1,"t0":1000,"dt":0.001,"x":1'),
    body("[1]", head='"seq":1,"t0":1000'),
    b'{"seq":1,"t0":1000,"dt":0.001,"va":[1],"ia":[1]} trailing',
    b"not json", b"",
]  # fmt: skip


def refused_alike(b: bytes | str, read: Any, parse: Any, schema: Any) -> None:
    """``b`` is left to the schema by the direct ``read``, and ``parse`` refuses it in
    the schema's words."""
    assert read(b) is None
    with pytest.raises(ValidationError) as expected:
        schema.validate_json(b)
    with pytest.raises(ValidationError) as got:
        parse(b)
    assert words(got.value) == words(expected.value)


@pytest.mark.parametrize("b", BAD, ids=range(len(BAD)))
def test_a_refused_body_is_refused_in_the_schemas_words(b: bytes) -> None:
    refused_alike(b, read_one, parse_one, _ONE)


def test_what_the_schema_coerces_it_still_accepts() -> None:
    # Lax JSON the schema takes (a numeric string, a float seq of integral value): the
    # direct read leaves it to the schema, which accepts it as before.
    for b in (body('["1.5"]'), body("[1]", head=f'"seq":2.0,"t0":{T0!r},"dt":0.001')):
        assert read_one(b) is None
        same(parse_one(b), by_schema(b))


def test_a_gateways_list_reads_as_the_schema_reads_it() -> None:
    one = '{"drive_id":"%s","seq":%d,"t0":%r,"dt":0.001,"va":[1.25,2.5],"ia":[0.5,-3e-2]}'
    b = "[" + ",".join(one % (d, k, T0 + k) for k, d in enumerate(["a", "b.c", "D_9"])) + "]"
    assert read_many(b) is not None
    expected = [Batch.of(x) for x in _MANY.validate_json(b)]
    got = parse_many(b)
    assert len(got) == 3
    for g, e in zip(got, expected, strict=True):
        same(g, e)
    assert read_many("[]") == [] and parse_many("[]") == []
    for bad in (b.replace('"b.c"', '"b c"'), b.replace('"D_9"', '"' + "x" * 65 + '"'),
                b.replace(',"drive_id":"a"', "").replace('{"drive_id":"a",', "{")):  # fmt: skip
        refused_alike(bad, read_many, parse_many, _MANY)


#: What msgspec skips less strictly than the schema's parser, or cannot read at all
#: (found by review): each must reach the schema, and be refused in its words.
TRICKY = [
    body("[0." + "0" * 99_999 + "5e1000000]"),  # an exponent past the scanner's cap
    b'{"va":"\xff","seq":1,"t0":1000,"dt":0.001,"ia":[2],"va":[1]}',  # invalid UTF-8, overwritten
    b'{"va":' + b"[" * 300 + b"]" * 300 + b',"seq":1,"t0":1000,"dt":0.001,"ia":[2],"va":[1]}',
    b'{"va":' + b'{"a":' * 300 + b"1" + b"}" * 300 + b',"seq":1,"t0":1000,"dt":0.001,'
    b'"ia":[2],"va":[1]}',
    b'{"x\xff":1,"seq":1,"t0":1000,"dt":0.001,"va":[1],"ia":[2]}',  # invalid UTF-8 in a key
    body("[" * 5000 + "1" + "]" * 5000),  # deeper than msgspec's recursion
    body("[" * 5000),
]  # fmt: skip


@pytest.mark.parametrize("b", TRICKY, ids=range(len(TRICKY)))
def test_what_msgspec_reads_less_strictly_goes_to_the_schema(b: bytes) -> None:
    refused_alike(b, read_one, parse_one, _ONE)


def test_a_gateways_list_with_what_msgspec_skips_goes_to_the_schema() -> None:
    one = b'{"drive_id":"a","seq":1,"t0":1000.5,"dt":0.001,"ia":[2],"va":[1]}'
    deep = b'{"drive_id":"b","va":' + b'{"a":' * 300 + b"1" + b"}" * 300 + one[16:]
    for b in (b"[" + one + b"," + deep + b"]", b"[" + one.replace(b'"a"', b'"\xff"') + b"]",
              b"[" + one + b"," + b"[" * 3000 + b"]" * 3000 + b"]"):  # fmt: skip
        refused_alike(b, read_many, parse_many, _MANY)


def test_a_header_past_the_budget_is_read_by_the_schema_as_before() -> None:
    # Whitespace in a plain object is read in the one pass; where msgspec reads the body
    # (here: a repeated key), its budget outside the arrays still holds.
    head = f'"seq":3,"t0":{T0!r},' + " " * 300 + '"dt":0.001'
    plain = body("[1.5,2]", "[0.25,-1]", head=head)
    assert scan_one(np.frombuffer(plain, np.uint8), _POW10)[-1]
    same(parse_one(plain), by_schema(plain))
    padded = body("[1.5,2]", "[0.25,-1]", head='"seq":9,' + head)
    assert read_one(padded) is None
    same(parse_one(padded), by_schema(padded))
    snug = body("[1.5,2]", "[0.25,-1]",
                head=f'"seq":9,"seq":3,"t0":{T0!r},' + " " * 150 + '"dt":0.001')  # fmt: skip
    assert read_one(snug) is not None
    same(parse_one(snug), by_schema(snug))


def one_pass(b: bytes | str) -> bool:
    raw = b.encode() if isinstance(b, str) else b
    return bool(scan_one(np.frombuffer(raw, np.uint8), _POW10)[-1])


#: A header's numbers as gateways write them: repr, fixed decimals, exponents, integers.
TIME_FORMATS = [repr, lambda x: f"{x:.6f}", lambda x: f"{x:.3f}", lambda x: f"{x:.9e}",
                lambda x: f"{x:.17g}", lambda x: f"{x:.20f}", lambda x: str(round(x))]  # fmt: skip
KEYS = ("seq", "t0", "dt", "va", "ia")


@settings(max_examples=300, deadline=None)
@given(st.permutations(KEYS), st.integers(0, 2**63 - 1),
       st.floats(1.0, 1e11, exclude_max=True), st.floats(1e-6, 1.0, exclude_min=True),
       st.sampled_from(range(len(TIME_FORMATS))), st.sampled_from(["", " ", "\n\t", "\r "]),
       st.lists(signals, min_size=1, max_size=5))  # fmt: skip
def test_the_plain_object_gateways_write_is_read_in_one_pass_as_the_schema_reads_it(
    keys, seq, t0, dt, fmt, ws, xs
) -> None:
    arr = "[" + ",".join(f"{x:.6g}" for x in xs) + "]"  # on the arrays' exact path
    value = {"seq": str(seq), "t0": TIME_FORMATS[fmt](t0), "dt": TIME_FORMATS[fmt](dt),
             "va": arr, "ia": arr}  # fmt: skip
    b = ws + "{" + ",".join(f'{ws}"{k}"{ws}:{ws}{value[k]}{ws}' for k in keys) + "}" + ws
    try:
        expected = by_schema(b)
    except ValidationError:
        assert read_one(b) is None  # a dt that rounds to a bound, say: the schema words it
        return
    assert one_pass(b), b
    same(parse_one(b), expected)
    same(parse_one(b.encode()), expected)


#: Objects the one pass leaves to msgspec (which reads each as the schema does).
NOT_PLAIN = [
    body("[1]", head=f'"seq":2,"seq":3,"t0":{T0!r},"dt":0.001'),  # a repeated key: the last
    body("[1]", head=f'"s\\u0065q":3,"t0":{T0!r},"dt":0.001'),  # an escaped key
    body("[1]", "[2]", head=f'"seq":3,"t0":{T0!r},"dt":0.001,"va":[9]'),  # va twice
]  # fmt: skip


@pytest.mark.parametrize("b", NOT_PLAIN, ids=range(len(NOT_PLAIN)))
def test_what_the_one_pass_leaves_msgspec_reads_as_the_schema_does(b: bytes) -> None:
    assert not one_pass(b)
    assert read_one(b) is not None
    same(parse_one(b), by_schema(b))


@pytest.mark.parametrize("head", [
    '"seq":' + "1" * 5000 + ',"t0":1000,"dt":0.001',  # past int()'s digit limit
    '"seq":01,"t0":1000,"dt":0.001', '"seq":1.5,"t0":1000,"dt":0.001',
    '"seq":1,"t0":1e999,"dt":0.001', '"seq":1,"t0":-5,"dt":0.001',
    '"seq":1,"t0":1000,"dt":1e-7', '"seq":1,"t0":1000,"dt":.5', '"seq":1,"t0":1000.,"dt":0.5',
    '"seq":1,"t0":1000,"dt":0.001,"dt":null', '"seq":1,"t0":1000,"dt":0.001,',
])  # fmt: skip
def test_a_header_the_schema_refuses_is_refused_in_its_words(head: str) -> None:
    refused_alike(body("[1]", head=head), read_one, parse_one, _ONE)
