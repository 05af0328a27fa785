"""A scale-out worker follows a drive's record changed on an API node (``Fleet.follow_record``),
on a real SQLite store: the runtime goes on under the new configuration with what only it
holds, and a calibration the record lost on the way is kept."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.batch import Batch
from dcmonitor.service.fleet import Fleet
from dcmonitor.service.schemas import DriveConfig
from dcmonitor.service.store import DriveRecord, open_store
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S, synthetic_run


def _run(main: Callable[[], Coroutine[Any, Any, None]]) -> None:
    """``main()`` on an event loop of its own thread (a browser test's loop may be running
    on this one)."""
    with ThreadPoolExecutor(1) as ex:
        ex.submit(asyncio.run, main()).result()


def _fleet(tmp_path: Path) -> Fleet:
    return Fleet(open_store(f"sqlite:///{tmp_path / 'f.db'}"), 1.0, raw_buffer_s=60.0)


def test_a_reconfiguration_elsewhere_keeps_the_runtime_and_its_raw_samples(
    tmp_path: Path,
) -> None:
    async def main() -> None:
        fleet = _fleet(tmp_path)
        rec = await fleet.create("m1", DriveConfig(cold_at_creation=False))
        run = synthetic_run(MotorParameters(), 2.0, noise_seed=3)
        for seq in range(2):
            b = run.batch(seq, n=1000)
            await fleet.ingest("m1", Batch(seq, float(b["t0"]), float(b["dt"]),
                                           np.array(b["va"]), np.array(b["ia"])))  # fmt: skip
        before = fleet.runtime("m1")
        held = before.raw.extent()
        assert held is not None
        # An API node renames the drive and sets a new ambient: the record changes.
        config = before.config.model_copy(update={"name": "mill 1", "ambient_c": 25.0})
        fleet._store.update_drive(DriveRecord("m1", config.model_dump(mode="json"),
                                              rec.created_at, rec.updated_at + 1))  # fmt: skip
        await fleet.follow_record("m1")
        after = fleet.runtime("m1")
        assert after is not before and after.config == config
        assert after.raw.extent() == held and after.last_seq == 1
        assert float(after.estimator.state[2]) == float(before.estimator.state[2])
        # Deleted there: dropped here.
        fleet._store.delete_drive("m1")
        await fleet.follow_record("m1")
        assert not fleet.has("m1")
        fleet._store.close()

    _run(main)


def test_a_calibration_the_record_lost_is_kept_and_written_again(tmp_path: Path) -> None:
    """The worker calibrated Ra0 (3.43 to 3.6 ohm); a node then wrote the record from a
    copy read before the calibration's record write (its Ra0 the replaced 3.43). The
    runtime keeps 3.6 and writes the record again after its next batch."""

    async def main() -> None:
        fleet = _fleet(tmp_path)
        rec = await fleet.create("m1", DriveConfig(cold_at_creation=False))
        rt = fleet.runtime("m1")
        calibrated = rt.config.motor.model_copy(update={"Ra0": 3.6})
        rt.config = rt.config.model_copy(update={"motor": calibrated})
        rt.ra0_replaced = 3.43
        stale = DriveConfig(cold_at_creation=False, name="renamed")
        fleet._store.update_drive(DriveRecord("m1", stale.model_dump(mode="json"),
                                              rec.created_at, rec.updated_at + 1))  # fmt: skip
        await fleet.follow_record("m1")
        after = fleet.runtime("m1")
        assert after.config.name == "renamed" and after.config.motor.Ra0 == 3.6
        assert after.config_changed  # the record is written again after the next batch
        run = synthetic_run(MotorParameters(), 1.0, noise_seed=4)
        b = run.batch(0, n=1000, t0_s=RECENT_EPOCH_S)
        await fleet.ingest("m1", Batch(0, float(b["t0"]), float(b["dt"]), np.array(b["va"]),
                                       np.array(b["ia"])))  # fmt: skip
        stored = fleet._store.get_drive("m1")
        assert stored is not None and stored.config["motor"]["Ra0"] == 3.6
        assert stored.config["name"] == "renamed"
        fleet._store.close()

    _run(main)


def test_a_worker_asks_the_store_which_record_a_batch_is_for(tmp_path: Path) -> None:
    """The nodes' clocks need not agree: a drive created anew on a node whose clock is
    behind has an earlier creation time than the former one. A worker that missed the
    notice still runs the former drive; the new drive's batches are applied to the new
    record (adopted), and a batch for the former record is refused."""
    from dcmonitor.service.jetstream.worker import Worker
    from dcmonitor.service.settings import Settings

    async def main() -> None:
        store = open_store(f"sqlite:///{tmp_path / 'w.db'}")
        worker = Worker(Settings(), store, "w-test")
        config = DriveConfig(cold_at_creation=False).model_dump(mode="json")
        store.create_drive(DriveRecord("m1", config, 1000.0, 1000.0))
        assert (await worker.fleet.adopt("m1")).created_at == 1000.0
        store.delete_drive("m1")  # on a node; the worker does not hear of it
        store.create_drive(DriveRecord("m1", config, 996.0, 996.0))  # a clock 4 s behind
        assert await worker._same_drive("m1", 996.0)
        assert worker.fleet.runtime("m1").created_at == 996.0
        assert not await worker._same_drive("m1", 1000.0)  # the former drive's batch
        assert worker.fleet.runtime("m1").created_at == 996.0
        store.close()

    _run(main)
