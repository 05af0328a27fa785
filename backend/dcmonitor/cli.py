"""The ``dcmonitor`` command: ``replay`` recorded samples, ``simulate`` a drive.

Exit codes: 0 done, 2 bad input (file, parameters or rows; the message names
the problem on stderr).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError
from tqdm import tqdm

from dcmonitor.estimation.calibration import calibrate_cold_start
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.motor_file import read_motor_document
from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.replay import COLUMNS, ReplayResult, replay
from dcmonitor.samples_csv import Samples, SamplesCsvError, read_samples_csv
from dcmonitor.simulation.runner import run_scenario
from dcmonitor.simulation.scenarios import SCENARIOS
from dcmonitor.simulation.simulator import TRUTH_COLUMNS, TRUTH_UNITS

if TYPE_CHECKING:
    from dcmonitor.service.settings import Settings

EXIT_BAD_INPUT = 2


class CliError(Exception):
    """A user error: printed as one message, exit code 2."""


Model = TypeVar("Model", bound=BaseModel)


def _load_model(kind: type[Model], path: str | None, what: str) -> Model:
    """Validate a JSON file into ``kind``; any problem becomes one CliError naming the field."""
    if path is None:
        return kind()
    try:
        return kind.model_validate_json(Path(path).read_bytes())
    except OSError as e:
        raise CliError(f"{what} {path}: {e.strerror}") from e
    except ValidationError as e:
        raise CliError(f"{what} {path}: {_problems(e)}") from e


def _load_motor(path: str | None) -> MotorParameters:
    """``--motor``: plain parameters or a commissioning document (physics.motor_file)."""
    if path is None:
        return MotorParameters()
    try:
        return read_motor_document(Path(path).read_bytes()).motor
    except OSError as e:
        raise CliError(f"--motor {path}: {e.strerror}") from e
    except ValidationError as e:
        raise CliError(f"--motor {path}: {_problems(e)}") from e


def _problems(e: ValidationError) -> str:
    return "; ".join(
        f"{'.'.join(str(p) for p in err['loc']) or '(file)'}: {err['msg']}" for err in e.errors()
    )


def _read(path: str, show_progress: bool) -> Samples:
    bar = tqdm(
        desc="parse", unit="B", unit_scale=True, file=sys.stderr, disable=not show_progress or None
    )

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        return read_samples_csv(path, progress=progress)
    except SamplesCsvError as e:
        raise CliError(f"{path}: {e}") from e
    finally:
        bar.close()


def _report_bad_rows(path: str, samples: Samples, skip: bool, err: TextIO) -> None:
    if samples.n_bad == 0:
        return
    for row in samples.bad_rows:
        where = f"{path}:{row.line}"
        col = f" {row.column}:" if row.column else ""
        print(f"{where}:{col} {row.reason}: {row.text}", file=err)
    if samples.n_bad > len(samples.bad_rows):
        print(f"... and {samples.n_bad - len(samples.bad_rows)} more bad rows", file=err)
    if not skip:
        raise CliError(
            f"{path}: {samples.n_bad} bad rows; fix them or pass --skip-bad-rows to replay "
            "the others"
        )
    listed = (
        "listed above"
        if samples.n_bad == len(samples.bad_rows)
        else (f"the first {len(samples.bad_rows)} listed above")
    )
    print(f"{path}: skipped {samples.n_bad} bad rows ({listed})", file=err)


# Time keeps microseconds whatever its size (epoch stamps); the rest 10 significant digits.
_FORMATS = ["%.6f" if name == "t" else "%.10g" for name, _ in COLUMNS]


def _write(result: ReplayResult, out: TextIO) -> None:
    out.write(",".join(name for name, _ in COLUMNS) + "\n")
    np.savetxt(out, result.matrix(), delimiter=",", fmt=_FORMATS)


def cmd_replay(args: argparse.Namespace) -> None:
    motor = _load_motor(args.motor)
    settings = _load_model(EstimatorSettings, args.settings, "--settings")
    if not (args.every > 0 and math.isfinite(args.every)):
        raise CliError(f"--every: must be a finite number of seconds > 0 (got {args.every})")
    if not (args.theta_max_k > 0 and math.isfinite(args.theta_max_k)):
        raise CliError(f"--theta-max-k: must be a finite rise > 0 K (got {args.theta_max_k})")
    show = not args.no_progress
    samples = _read(args.samples, show)
    _report_bad_rows(args.samples, samples, args.skip_bad_rows, sys.stderr)
    ambient = samples.ambient_c if samples.ambient_c is not None else args.ambient_c
    if args.cold_start:
        first_ambient = float(ambient[0]) if isinstance(ambient, np.ndarray) else float(ambient)
        try:
            cal = calibrate_cold_start(
                motor, settings, samples.t, samples.va, samples.ia, ambient_c=first_ambient
            )
        except ValueError as e:
            raise CliError(f"--cold-start: {e}") from e
        motor = cal.motor
        settings = settings.model_copy(update={"ra0_relative_sd": cal.ra0_relative_sd})
        print(
            f"cold start: Ra0 calibrated x {cal.ratio:.4f} to {motor.Ra0:.4f} ohm "
            f"(+-{cal.ra0_relative_sd:.1%}) from {cal.rows_used} s of running; the window "
            f"read x {cal.reading_ratio:.4f} +-{cal.reading_sd:.1%}",
            file=sys.stderr,
        )
    with tqdm(
        total=samples.t.size, desc="filter", unit="row", unit_scale=True, file=sys.stderr,
        disable=not show or None,
    ) as bar:  # fmt: skip
        try:
            result = replay(
                samples.t, samples.va, samples.ia, motor=motor, settings=settings,
                ambient_c=ambient, every_s=args.every, theta_max_k=args.theta_max_k,
                progress=lambda done: bar.update(done - bar.n),
            )  # fmt: skip
        except ValueError as e:  # e.g. an ambient_c outside the copper model
            raise CliError(f"{args.samples}: {e}") from e
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if result.clipped or result.gaps or result.numeric_resets:
        print(
            f"note: {result.clipped} clipped samples not trusted, {result.gaps} gaps bridged, "
            f"{result.numeric_resets} numeric resets",
            file=sys.stderr,
        )
    if result.episodes:
        print(
            f"warning: {result.implausible} samples in {result.episodes} episodes flagged "
            "implausible and held as a prediction (column implausible_fraction)",
            file=sys.stderr,
        )
    if args.out is None:
        _write(result, sys.stdout)
    else:
        with open(args.out, "w", encoding="utf-8", newline="") as f:
            _write(result, f)


def cmd_simulate(args: argparse.Namespace) -> None:
    if not (args.fs > 0 and math.isfinite(args.fs)):
        raise CliError(f"--fs: must be a finite rate > 0 Hz (got {args.fs})")
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise CliError(f"--duration: must be a finite number of minutes > 0 (got {args.duration})")
    duration_s = None if args.duration is None else args.duration * 60.0
    minutes = (duration_s or SCENARIOS[args.scenario].duration_s) / 60.0
    with tqdm(total=round(minutes * 60.0), desc="simulate", unit="s", file=sys.stderr,
              disable=args.no_progress or None) as bar:  # fmt: skip
        try:
            sim = run_scenario(
                args.scenario, args.fs, duration_s, args.seed,
                progress=lambda done: bar.update(round(done) - bar.n),
            )  # fmt: skip
        except ValueError as e:
            raise CliError(str(e)) from e
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "samples.csv", "w", encoding="utf-8", newline="") as f:
        f.write("t,va,ia\n")
        np.savetxt(f, np.column_stack([sim.t, sim.va, sim.ia]), fmt="%.6f,%.4f,%.5f")
    with open(out / "truth.csv", "w", encoding="utf-8", newline="") as f:
        f.write(",".join(TRUTH_COLUMNS) + "\n")
        np.savetxt(f, sim.truth, delimiter=",", fmt="%.6f")
    print(f"wrote {sim.t.size} samples to {out / 'samples.csv'} and truth to {out / 'truth.csv'}")


def uvicorn_options(settings: Settings) -> dict[str, Any]:
    """uvloop and httptools (the C event loop and HTTP parser), each answer in one write:
    ingest is request-bound."""
    from dcmonitor.service.http_protocol import HeadAndBodyProtocol

    return {"host": settings.host, "port": settings.port, "loop": "uvloop",
            "http": HeadAndBodyProtocol,
            "access_log": settings.access_log, "ws_max_size": settings.ws_max_message_bytes,
            "ws_per_message_deflate": settings.ws_deflate}  # fmt: skip


def cmd_serve(args: argparse.Namespace) -> None:
    import uvicorn

    from dcmonitor.service.app import create_app
    from dcmonitor.service.settings import Settings
    from dcmonitor.service.shards.supervisor import serve as serve_sharded
    from dcmonitor.service.shards.supervisor import worker_count

    overrides = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    try:
        settings = Settings(**overrides)
        settings.check_database_url()
        settings.check_opcua()
    except (ValidationError, ValueError) as e:
        raise CliError(str(e)) from e
    count = worker_count(settings)
    if count > 1:  # every core: processes sharing the drives
        logging.basicConfig(level=logging.INFO, format="%(message)s")
        sys.exit(serve_sharded(settings, count))
    uvicorn.run(create_app(settings, settle_heap=True), **uvicorn_options(settings),
                log_level="info")  # fmt: skip


def cmd_worker(args: argparse.Namespace) -> None:
    from dcmonitor.service.jetstream.worker import run_worker
    from dcmonitor.service.settings import Settings

    try:
        settings = Settings()
        settings.check_database_url()
        settings.check_scale_out()
    except (ValidationError, ValueError) as e:
        raise CliError(str(e)) from e
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    run_worker(settings)


def cmd_demo(args: argparse.Namespace) -> None:
    import threading

    import uvicorn

    from dcmonitor.service.app import create_app
    from dcmonitor.service.auth import new_token
    from dcmonitor.service.settings import Settings
    from dcmonitor.service.store import open_store
    from dcmonitor.simulation.gateway import demo_fleet, run_fleet

    overrides = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    settings = Settings(**overrides)
    url = f"http://{settings.host}:{settings.port}"
    # Fresh tokens each run (the last run's demo tokens are revoked): an admin token for
    # the person at the dashboard, and one gateway token per emulated drive.
    store = open_store(settings.database_url)
    now = time.time()
    for old in store.list_tokens():
        if old.label.startswith("demo") and old.revoked_at is None:
            store.revoke_token(old.id, now)
    admin, rec = new_token("admin", label="demo admin")
    store.create_token(rec)
    gateways: dict[str, str] = {}
    for drive in demo_fleet(args.drives):
        gateways[drive.id], rec = new_token("gateway", (drive.id,), label="demo gateway")
        store.create_token(rec)
        cp = store.checkpoint(drive.id)
        if cp is not None and cp[0] > LEGACY_DEMO_SEQ:  # numbered by samples, not batches
            store.delete_drive(drive.id)
            print(f"dcmonitor: re-created {drive.id} (its batches were numbered by an older "
                  "version)", flush=True)  # fmt: skip
    store.close()
    stop = threading.Event()
    run_fleet(url, args.drives, stop, admin_token=admin, gateway_tokens=gateways)
    print(f"dcmonitor: {args.drives} simulated drives streaming; dashboard at {url}/  "
          f"(API docs: {url}/docs; Ctrl-C stops)", flush=True)  # fmt: skip
    print(f"dcmonitor: admin token for the dashboard and the API (this run only):\n{admin}",
          flush=True)  # fmt: skip
    try:
        uvicorn.run(create_app(settings, settle_heap=True), **uvicorn_options(settings),
                    log_level="warning")  # fmt: skip
    finally:
        stop.set()


#: Before batch numbering, the demo's seq counted samples (epoch ms, about 1.7e12).
LEGACY_DEMO_SEQ = 10**11


def cmd_fleet(args: argparse.Namespace) -> None:
    import os
    import threading

    from dcmonitor.simulation.gateway import run_fleet

    token = os.environ.get("DCMONITOR_TOKEN", "")
    if not token:
        raise CliError("DCMONITOR_TOKEN: an admin token is needed to create and feed the drives "
                       "(dcmonitor token create --role admin)")  # fmt: skip
    stop = threading.Event()
    run_fleet(args.url.rstrip("/"), args.drives, stop, admin_token=token)
    print(f"dcmonitor: {args.drives} simulated drives streaming to {args.url}", flush=True)
    try:
        stop.wait(args.seconds if args.seconds else None)
    except KeyboardInterrupt:
        pass
    stop.set()


def cmd_token(args: argparse.Namespace) -> None:
    from dcmonitor.service.auth import new_token
    from dcmonitor.service.settings import Settings
    from dcmonitor.service.store import StoreError, open_store

    try:
        store = open_store(Settings().database_url)
    except (ValidationError, ValueError, StoreError) as e:
        raise CliError(str(e)) from e
    try:
        if args.token_command == "create":
            try:
                token, rec = new_token(args.role, tuple(args.drive), args.label)
            except ValueError as e:
                raise CliError(str(e)) from e
            store.create_token(rec)
            bound = f" for drives {', '.join(rec.drives)}" if rec.drives else ""
            print(f"created {rec.role} token {rec.id}{bound}; it is shown only now:", flush=True)
            print(token)
        elif args.token_command == "list":
            print("id        role     created (UTC)        revoked (UTC)        drives  label")
            for r in store.list_tokens():
                print(f"{r.id:9s} {r.role:8s} {_utc(r.created_at):20s} "
                      f"{_utc(r.revoked_at) if r.revoked_at else '-':20s} "
                      f"{','.join(r.drives) or '-'}  {r.label}")  # fmt: skip
        elif not store.revoke_token(args.token_id, time.time()):
            raise CliError(f"token_id: no valid token {args.token_id!r}")
        else:
            print(f"revoked token {args.token_id}")
    finally:
        store.close()


def _utc(t: float) -> str:
    return datetime.fromtimestamp(t, tz=UTC).strftime("%Y-%m-%d %H:%M:%S")


def _bind_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", help="bind address (default 127.0.0.1, or DCMONITOR_HOST)")
    p.add_argument("--port", type=int, help="TCP port (default 8000, or DCMONITOR_PORT)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dcmonitor", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    columns = "\n".join(f"  {name}: {unit}" for name, unit in COLUMNS)
    rp = sub.add_parser(
        "replay",
        help="estimate speed and temperature from a recorded t,va,ia CSV",
        description="Replay a CSV with header t,va,ia (s, V, A; interval means stamped at each "
        "interval's end; optional ambient_c column, degC) through the estimator.",
        epilog=f"output columns:\n{columns}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    rp.add_argument("samples", metavar="SAMPLES.csv")
    rp.add_argument(
        "--motor", metavar="MOTOR.json", help="motor parameters (default: the paper's 3 kW motor)"
    )
    rp.add_argument(
        "--settings", metavar="SETTINGS.json", help="estimator settings (default: the product's)"
    )
    rp.add_argument(
        "--every", type=float, default=1.0, metavar="SECONDS", help="output interval, s (default 1)"
    )
    rp.add_argument("--out", metavar="OUT.csv", help="output file (default: stdout)")
    rp.add_argument(
        "--ambient-c",
        type=float,
        default=20.0,
        help="ambient, degC, if the file has no ambient_c column (default 20)",
    )
    rp.add_argument(
        "--theta-max-k",
        type=float,
        default=105.0,
        help="permitted temperature rise for the limits, K (default 105, class F)",
    )
    rp.add_argument(
        "--skip-bad-rows",
        action="store_true",
        help="replay the good rows when some are bad (they are still listed)",
    )
    rp.add_argument(
        "--cold-start",
        action="store_true",
        help="the motor is at ambient at the first sample: calibrate Ra0 from 300 s of running",
    )
    rp.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    rp.set_defaults(func=cmd_replay)

    truth_cols = ", ".join(f"{c} ({u})" for c, u in zip(TRUTH_COLUMNS, TRUTH_UNITS, strict=True))
    sp = sub.add_parser(
        "simulate",
        help="write gateway-style samples and the true state of a simulated drive",
        description="Simulate a drive and write DIR/samples.csv (t,va,ia: interval means, the "
        f"format replay reads) and DIR/truth.csv, one row per second: {truth_cols}.",
        epilog="scenarios:\n"
        + "\n".join(
            f"  {name} ({sc.duration_s / 60:.0f} min): {sc.description}"
            for name, sc in SCENARIOS.items()
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sp.add_argument("scenario", choices=sorted(SCENARIOS))
    sp.add_argument("--fs", type=float, default=1000.0, metavar="HZ", help="sample rate, Hz")
    sp.add_argument(
        "--duration", type=float, metavar="MIN", help="minutes (default: the scenario's)"
    )
    sp.add_argument("--seed", type=int, default=1, help="seed of the measurement noise")
    sp.add_argument("--out", required=True, metavar="DIR", help="output folder")
    sp.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    sp.set_defaults(func=cmd_simulate)

    sv = sub.add_parser(
        "serve",
        help="run the monitoring service",
        description="Run the monitoring service. Every setting also comes from the "
        "environment (DCMONITOR_HOST, DCMONITOR_PORT, DCMONITOR_DATABASE_URL, "
        "DCMONITOR_HISTORY_RESOLUTION_S, ...) or a JSON file named by DCMONITOR_CONFIG_FILE.",
    )
    _bind_args(sv)
    sv.set_defaults(func=cmd_serve)

    wk = sub.add_parser(
        "worker",
        help="scale-out: apply the stream's batches (with DCMONITOR_NATS_URL)",
        description="A scale-out worker: takes its share of the stream partitions at "
        "DCMONITOR_NATS_URL by lease, applies their batches in order and commits them with "
        "their stream position to the PostgreSQL store at DCMONITOR_DATABASE_URL. Start as "
        "many as the load needs, on any machine; SIGTERM hands the partitions back.",
    )
    wk.set_defaults(func=cmd_worker)

    fl = sub.add_parser(
        "fleet",
        help="stream simulated drives to a running service, as gateways would",
        description="Emulated gateways of simulated thyristor drives (the demo's) streaming to "
        "the service at --url, half over HTTP and half over WebSocket. The admin token that "
        "creates and feeds the drives comes from DCMONITOR_TOKEN.",
    )
    fl.add_argument("--url", required=True, help="the service, e.g. http://backend:8000")
    fl.add_argument("--drives", type=int, default=6, help="how many drives (default 6)")
    fl.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: never)")
    fl.set_defaults(func=cmd_fleet)

    tk = sub.add_parser(
        "token",
        help="create, list or revoke API tokens in the configured database",
        description="Bearer tokens for the API, stored hashed in the database that "
        "DCMONITOR_DATABASE_URL names. Roles: admin (configure drives), gateway (write "
        "samples of its --drive drives), viewer (read, acknowledge alarms).",
    )
    tks = tk.add_subparsers(dest="token_command", required=True)
    tc = tks.add_parser("create", help="a new token, printed once as the last line of stdout")
    tc.add_argument("--role", required=True, choices=["admin", "gateway", "viewer"])
    tc.add_argument("--drive", action="append", default=[], metavar="ID",
                    help="a drive a gateway token may write (repeat for several)")  # fmt: skip
    tc.add_argument("--label", default="", help="a note shown by list (who or what it is for)")
    tks.add_parser("list", help="all tokens, valid and revoked (never their text)")
    tr = tks.add_parser("revoke", help="revoke a token by its id (takes effect within 1 s)")
    tr.add_argument("token_id")
    tk.set_defaults(func=cmd_token)

    dm = sub.add_parser(
        "demo",
        help="run the service with a simulated fleet streaming to it (what make run does)",
        description="Run the service on its configured database and start simulated gateways: "
        "thyristor-fed drives (steady, erratic, overheating, stopped, ...) sending 1 kHz "
        "interval means in real time, half over HTTP batches, half over WebSocket.",
    )
    _bind_args(dm)
    dm.add_argument("--drives", type=int, default=7, help="simulated drives (default 7)")
    dm.set_defaults(func=cmd_demo)

    from dcmonitor import commissioning_cli  # it imports CliError from here

    commissioning_cli.add_parsers(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except CliError as e:
        print(f"dcmonitor {args.command}: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(main())
