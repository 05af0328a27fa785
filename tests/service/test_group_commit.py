"""The batches of one event-loop turn are committed together, on SQLite and PostgreSQL:
each is acknowledged only once durable, and a bad one fails alone."""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from dcmonitor.service.commit import GroupCommitter
from dcmonitor.service.store import DriveRecord, HistoryRow, SqliteStore, Store, open_store
from dcmonitor.simulation.ripple_plant import RECENT_EPOCH_S
from serving import held_writers_turn

T0 = float(int(RECENT_EPOCH_S) // 3600 * 3600)


def _write(store: Store, drive: str, seq: int) -> Any:
    rows = [HistoryRow(T0 + seq, 60.0, 40.0, 86.0, 7.5, True, 1.5, 0.0)]
    snap = {"seq": seq, "x": np.array([1.0, -0.0, 5e-324])}
    return store.prepare_batch(drive, seq, rows, snap, samples=1000)


def _commit_turn(store: Store, seqs: dict[str, int]) -> list[BaseException | None]:
    """Queue a batch of each drive in one turn of an event loop (on a thread of its own, as
    the suite's browser tests keep a loop on this one), then wait for every outcome."""

    async def turn() -> list[BaseException | None]:
        committer = GroupCommitter(store)
        futures = [asyncio.wrap_future(committer.commit(_write(store, d, s)))
                   for d, s in seqs.items()]  # fmt: skip
        return await asyncio.gather(*futures, return_exceptions=True)

    with ThreadPoolExecutor(1) as ex:
        return ex.submit(asyncio.run, turn()).result()


def test_one_turns_batches_all_land_and_survive_a_restart(store_url: str) -> None:
    store = open_store(store_url)
    drives = [f"d{k}" for k in range(12)]
    for d in drives:
        store.create_drive(DriveRecord(d, {}, 1.0, 1.0))
    for seq in range(3):
        assert _commit_turn(store, dict.fromkeys(drives, seq)) == [None] * 12
    store.close()
    again = open_store(store_url)  # durable: a new store (a restart) reads every batch
    for d in drives:
        stats = again.ingest_stats(d)
        assert stats is not None and (stats.last_seq, stats.batches, stats.samples) == (2, 3, 3000)
        assert [r.t for r in again.history(d, T0 - 1, T0 + 10)] == [T0, T0 + 1, T0 + 2]
        cp = again.checkpoint(d)
        assert cp is not None and cp[0] == 2
        # The state vectors come back bit for bit (binary in the checkpoint).
        assert cp[1]["x"].tobytes() == np.array([1.0, -0.0, 5e-324]).tobytes()
    again.close()


def test_a_bad_batch_fails_alone_in_its_group(store_url: str) -> None:
    store = open_store(store_url)
    for d in ("a", "b", "c"):
        store.create_drive(DriveRecord(d, {}, 1.0, 1.0))
    outcomes = _commit_turn(store, {"a": 1, "b": 2**64, "c": 1})  # b: seq overflows
    assert outcomes[0] is None and outcomes[2] is None
    assert isinstance(outcomes[1], Exception)
    assert store.checkpoint("b") is None and store.history("b", 0.0, 1e12) == []
    assert [store.checkpoint(d)[0] for d in ("a", "c")] == [1, 1]  # type: ignore[index]
    store.close()


def test_a_write_whose_waiter_gave_up_does_not_stop_the_writer(store_url: str) -> None:
    """A cancelled wait (a worker handing a partition back mid-commit) must leave the
    writer thread working for every later write."""
    store = open_store(store_url)
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))
    with store._wlock:  # type: ignore[attr-defined]  # the writer busy with another group
        fut = store.submit(_write(store, "a", 1))
        assert fut.cancel()
    store.commit_batch("a", 2, [HistoryRow(T0 + 2, 60.0, 40.0, 86.0, 7.5, True)], {"seq": 2})
    stats = store.ingest_stats("a")
    assert stats is not None and stats.last_seq == 2
    store.close()


def test_the_loop_goes_on_while_another_process_has_the_writers_turn(tmp_path: Path) -> None:
    """A sharded service's other process committing: the event loop does not sleep until
    its turn (it goes on filtering the next batches); the batch lands once it comes."""
    db = tmp_path / "db.sqlite"
    store = SqliteStore(db)
    store.create_drive(DriveRecord("a", {}, 1.0, 1.0))

    async def meanwhile(release: Any) -> int:
        loop = asyncio.get_running_loop()
        done = asyncio.wrap_future(GroupCommitter(store).commit(_write(store, "a", 1)))
        ticks, t0 = 0, loop.time()
        while loop.time() - t0 < 0.5:
            await asyncio.sleep(0.01)
            ticks += 1
        assert not done.done()  # still the other process's turn
        release()
        await asyncio.wait_for(done, 30)
        return ticks

    try:
        with held_writers_turn(db) as release, ThreadPoolExecutor(1) as ex:
            ticks = ex.submit(asyncio.run, meanwhile(release)).result()
        assert ticks >= 10  # 50 turns of 10 ms in 0.5 s where the loop runs
        stats = store.ingest_stats("a")
        assert stats is not None and stats.last_seq == 1
    finally:
        store.close()
