"""The checkpoint's encoding: every float exact (NaN, infinities and arrays too); the JSON
checkpoints of earlier versions still read."""

from __future__ import annotations

import base64
import json
import math

import numpy as np

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.service.store import codec
from dcmonitor.simulation.ripple_plant import synthetic_run


def test_arrays_round_trip_bit_for_bit_and_nan_survives_elsewhere() -> None:
    x = np.array([[1.0 / 3.0, -0.0], [5e-324, 1e308]])
    odd = np.array([math.nan, math.inf, -math.inf])
    text = codec.encode({"x": x, "odd": odd, "none": np.zeros(0), "one": np.array(2.5),
                         "residual_k": math.nan, "top": -math.inf, "n": 3, "s": "ok",
                         "nested": {"l": [1.5, None, True, [math.nan]]}})  # fmt: skip
    assert text.isascii() and text.startswith(codec.MAGIC)
    back = codec.decode(text)
    assert back["x"].dtype == np.float64 and back["x"].shape == (2, 2)
    assert back["x"].tobytes() == x.tobytes() and back["odd"].tobytes() == odd.tobytes()
    assert back["none"].shape == (0,) and back["one"].shape == () and back["one"] == 2.5
    assert math.isnan(back["residual_k"]) and back["top"] == -math.inf
    assert back["n"] == 3 and back["s"] == "ok"
    assert back["nested"]["l"][:3] == [1.5, None, True] and math.isnan(back["nested"]["l"][3][0])
    assert codec.decode(text.encode()).keys() == back.keys()  # as bytes from a driver


def test_a_checkpoint_of_an_older_version_reads_as_it_was() -> None:
    old = {"version": 1, "x": [1.0, 2.0], "cooling": {"blocks": [[1.0, 2.0]]}}
    assert codec.decode(json.dumps(old)) == old
    # The JSON of the version before this encoding: arrays as base64 of float64.
    p = np.array([[4.0, 0.5], [0.5, 1e-9]])
    b64 = base64.b64encode(p.tobytes()).decode()
    tagged = '{"x":{"__f64__":"' + b64 + '","shape":[2,2]},"residual_k":NaN,"n":1}'
    back = codec.decode(tagged)
    assert back["x"].tobytes() == p.tobytes() and math.isnan(back["residual_k"])
    assert codec.decode(tagged.encode())["n"] == 1


def test_what_messagepack_cannot_hold_is_written_as_json() -> None:
    x = np.array([0.1, math.nan])
    text = codec.encode({"seq": 2**64, "x": x, "n": -(2**70)})
    assert text.startswith("{")
    back = codec.decode(text)
    assert back["seq"] == 2**64 and back["n"] == -(2**70)
    assert back["x"].tobytes() == x.tobytes()


def test_a_drives_checkpoint_reads_back_as_it_was_composed() -> None:
    from dcmonitor.service.batch import Batch
    from dcmonitor.service.checkpoint import compose
    from dcmonitor.service.runtime import DriveRuntime
    from dcmonitor.service.schemas import DriveConfig

    rt = DriveRuntime.build("m", DriveConfig())
    run = synthetic_run(rt.config.motor, 3.0, noise_seed=4)
    for k in range(3):
        sl = slice(1000 * k, 1000 * (k + 1))
        rt.apply(Batch(k, float(run.t[sl][0]), 0.001, run.va[sl], run.ia[sl]), 1.0,
                 rt.estimator.snapshot())  # fmt: skip
    snap = compose(rt)

    def same(a: object, b: object) -> bool:
        if isinstance(a, np.ndarray):
            return isinstance(b, np.ndarray) and a.tobytes() == b.tobytes()
        if isinstance(a, dict):
            return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        if isinstance(a, list | tuple):
            return isinstance(b, list) and len(a) == len(b) and all(map(same, a, b))
        if isinstance(a, float) and math.isnan(a):
            return isinstance(b, float) and math.isnan(b)
        return type(a) is type(b) and a == b

    assert same(snap, codec.decode(codec.encode(snap)))


def test_an_estimator_resumed_from_the_encoding_goes_on_exactly() -> None:
    run = synthetic_run(DriveEstimator().motor, 2.0, noise_seed=3)
    a = DriveEstimator()
    a.process(run.t[:1000], run.va[:1000], run.ia[:1000])
    b = DriveEstimator()
    b.restore(codec.decode(codec.encode(a.snapshot(arrays=True))))
    out_a = a.process(run.t[1000:], run.va[1000:], run.ia[1000:])
    out_b = b.process(run.t[1000:], run.va[1000:], run.ia[1000:])
    assert np.array_equal(out_a.theta_k, out_b.theta_k)
    assert np.array_equal(a.covariance, b.covariance)
