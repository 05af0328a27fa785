"""Binary batches (``application/vnd.dcmonitor.batch``): the same batch without JSON's
number parsing, checked against the same bounds, refused naming the field."""

from __future__ import annotations

import numpy as np
from fastapi.testclient import TestClient

from dcmonitor.service.batch import BINARY_MEDIA_TYPE, Batch, encode_binary
from dcmonitor.simulation.ripple_plant import SyntheticRun

BINARY = {"content-type": BINARY_MEDIA_TYPE}


def _binary(b: dict[str, object], **change: object) -> bytes:
    fields = b | change
    return encode_binary(Batch(int(fields["seq"]), float(fields["t0"]),  # type: ignore[arg-type]
                               float(fields["dt"]), np.array(fields["va"], dtype=float),  # type: ignore[arg-type]
                               np.array(fields["ia"], dtype=float)))  # fmt: skip


def test_a_binary_batch_gives_the_same_estimate_as_its_json(
    client: TestClient, short_run: SyntheticRun
) -> None:
    for d in ("j", "b"):
        assert client.post("/api/v1/drives", json={"id": d}).status_code == 201
    for seq in range(3):
        batch = short_run.batch(seq)
        as_json = client.post("/api/v1/drives/j/samples", json=batch)
        as_binary = client.post("/api/v1/drives/b/samples", content=_binary(batch),
                                headers=BINARY)  # fmt: skip
        assert as_json.status_code == as_binary.status_code == 200, as_binary.text
        want, got = as_json.json()["estimate"], as_binary.json()["estimate"]
        want.pop("drive_id"), got.pop("drive_id")
        assert got == want
    retry = client.post("/api/v1/drives/b/samples", content=_binary(short_run.batch(2)),
                        headers=BINARY)  # fmt: skip
    assert retry.json()["duplicate"] is True


def test_bad_binary_batches_are_refused_naming_the_field_and_change_nothing(
    client: TestClient, short_run: SyntheticRun
) -> None:
    assert client.post("/api/v1/drives", json={"id": "b"}).status_code == 201
    batch = short_run.batch(0)
    nan_va = list(batch["va"])  # type: ignore[call-overload]
    nan_va[3] = float("nan")
    cases = [
        (b"DCMB" + b"\0" * 10, ["body"]),
        (_binary(batch, dt=0.0), ["body", "dt"]),
        (_binary(batch, t0=-5.0), ["body", "t0"]),
        (_binary(batch, va=nan_va), ["body", "va", 3]),
        (_binary(batch, ia=[2e5] * len(nan_va)), ["body", "ia", 0]),
        (_binary(batch)[:-8], ["body"]),  # cut short
    ]
    for body, loc in cases:
        r = client.post("/api/v1/drives/b/samples", content=body, headers=BINARY)
        assert r.status_code == 422, (loc, r.text)
        assert r.json()["detail"][0]["loc"] == loc
    assert client.get("/api/v1/drives/b/ingest").json()["batches"] == 0
    many = client.post("/api/v1/samples", content=_binary(batch), headers=BINARY)
    assert many.status_code == 415  # a list of drives' batches is JSON only
