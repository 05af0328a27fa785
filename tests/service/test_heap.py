"""The garbage collector settled once the service has started (:mod:`dcmonitor.service.heap`).

Each check runs in a fresh interpreter: freezing the heap of the test process would keep
every later test's cyclic garbage for good.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

from dcmonitor.service.heap import FULL_EVERY


def _run(code: str, tmp_path: Path) -> dict[str, int]:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=tmp_path,
                         capture_output=True, text=True, check=True, timeout=120)  # fmt: skip
    result: dict[str, int] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


# Objects that outlive several young collections, as the drives' state does while a
# fleet starts streaming: under CPython's defaults they start a full collection each time
# they grow by a quarter of what the collector already holds.
CHURN = """
    import gc, json
    def churn(rounds):
        alive = []
        full0 = gc.get_stats()[2]["collections"]
        for k in range(rounds):
            alive.append([{"x": [k]} for _ in range(10)])
        return gc.get_stats()[2]["collections"] - full0
"""


def test_without_settling_a_drive_like_churn_runs_full_collections(tmp_path: Path) -> None:
    got = _run(CHURN + """
    print(json.dumps({"full": churn(20000), "frozen": gc.get_freeze_count()}))
    """, tmp_path)  # fmt: skip
    assert got["frozen"] == 0
    assert got["full"] >= 2  # the behaviour settle() is there to change


def test_settle_freezes_the_started_heap_and_spaces_out_full_collections(tmp_path: Path) -> None:
    got = _run(CHURN + """
    from dcmonitor.service.heap import settle
    before = len(gc.get_objects())
    frozen = settle()
    print(json.dumps({"full": churn(20000), "frozen": frozen, "before": before,
                      "threshold": gc.get_threshold()[2], "walked": len(gc.get_objects())}))
    """, tmp_path)  # fmt: skip
    assert got["threshold"] == FULL_EVERY
    assert got["frozen"] >= 0.9 * got["before"]  # start-up's objects, never walked again
    assert got["walked"] < 0.5 * got["before"]  # what a full collection still walks
    assert got["full"] == 0


def test_the_served_app_settles_its_heap_and_a_test_app_does_not(tmp_path: Path) -> None:
    code = """
    import gc, json, os
    os.environ["DCMONITOR_DATABASE_URL"] = "sqlite:///" + os.path.abspath("x.db")
    from fastapi.testclient import TestClient
    from dcmonitor.service.app import create_app
    out = {}
    for settle_heap in (False, True):
        with TestClient(create_app(settle_heap=settle_heap)) as c:
            assert c.get("/api/v1/drives").status_code in (200, 401)
            out[str(settle_heap)] = [gc.get_freeze_count(), gc.get_threshold()[2]]
    print(json.dumps(out))
    """
    got = _run(code, tmp_path)
    assert got["False"] == [0, 10]  # CPython's default, untouched
    assert got["True"][0] > 10_000 and got["True"][1] == FULL_EVERY
