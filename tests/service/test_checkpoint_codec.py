"""The checkpoint's encoding: state vectors exact in binary, everything else plain JSON."""

from __future__ import annotations

import json
import math

import numpy as np

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.service.store import codec
from dcmonitor.simulation.ripple_plant import synthetic_run


def test_arrays_round_trip_bit_for_bit_and_nan_survives_elsewhere() -> None:
    x = np.array([[1.0 / 3.0, -0.0], [5e-324, 1e308]])
    back = codec.decode(codec.encode({"x": x, "residual_k": math.nan, "n": 3, "s": "ok"}))
    assert back["x"].dtype == np.float64 and back["x"].shape == (2, 2)
    assert back["x"].tobytes() == x.tobytes()
    assert math.isnan(back["residual_k"]) and back["n"] == 3 and back["s"] == "ok"


def test_a_checkpoint_of_an_older_version_reads_as_it_was() -> None:
    old = {"version": 1, "x": [1.0, 2.0], "cooling": {"blocks": [[1.0, 2.0]]}}
    assert codec.decode(json.dumps(old)) == old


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
