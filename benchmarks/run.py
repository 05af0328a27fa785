"""`make bench`: kernel throughput vs filterpy, replay end to end, the service embedded and
scaled out, the dashboard and its fleet forecasts, and OPC UA and webhook latency, in one run."""

from __future__ import annotations

import os
import platform

from benchmarks import (
    dashboard,
    forecast,
    ingest,
    ingest_baseline,
    ingest_wrk,
    kernel,
    plant,
    replay,
    scale_out,
)


def main() -> None:
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")  # fmt: skip
    print("\n== EKF throughput, one core, 3 M samples (best of 3) ==")
    kernel.main()
    print("\n== replay ==")
    replay.main()
    print("\n== service ingest and history ==")
    ingest.main()
    ingest_baseline.main()
    print("\n== ingest under wrk (the defaults beside one process) ==")
    ingest_wrk.main()
    print("\n== scale-out (NATS JetStream, PostgreSQL) ==")
    scale_out.main()
    print("\n== dashboard ==")
    dashboard.main()
    forecast.main()
    print("\n== reaching the plant: OPC UA and webhooks ==")
    plant.main()


if __name__ == "__main__":
    main()
