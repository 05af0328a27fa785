"""docker-compose.yml and the Dockerfile: their structure, and what they start, run natively.

No container engine runs here, so the backend's command runs as a process with the
compose file's environment (only the database host and the port differ: the local
PostgreSQL, a free port), its healthcheck command is run against it, and the simulator
profile's command streams to it.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx2 as httpx
import yaml

from serving import ServeProcess, free_port, pg_schema

ROOT = Path(__file__).resolve().parents[1]


def _compose() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    return data


def test_compose_has_the_backend_a_database_with_a_volume_and_a_simulator_profile() -> None:
    c = _compose()
    services = c["services"]
    assert set(services) == {"db", "backend", "simulator", "nats", "ingest", "worker",
                             "prometheus", "grafana"}  # fmt: skip
    db, backend, sim = services["db"], services["backend"], services["simulator"]
    assert db["image"].startswith("postgres:")
    assert any(v.endswith(":/var/lib/postgresql/data") for v in db["volumes"])
    assert db["volumes"][0].split(":")[0] in c["volumes"]  # a named volume: data outlives
    assert "healthcheck" in db and "healthcheck" in backend
    assert backend["build"] == "." and backend["depends_on"]["db"]["condition"] == "service_healthy"
    env = backend["environment"]
    assert env["DCMONITOR_DATABASE_URL"].startswith("postgresql://")
    assert "@db:5432/" in env["DCMONITOR_DATABASE_URL"]
    assert env["DCMONITOR_HOST"] == "0.0.0.0"
    assert sim["profiles"] == ["simulator"] and sim["image"] == backend["image"]
    assert "http://backend:8000" in sim["command"]
    assert "DCMONITOR_TOKEN" in sim["environment"]
    # OPC UA: published, its certificate in a named volume, on a host name that stays.
    assert env["DCMONITOR_OPCUA_URL"].startswith("opc.tcp://0.0.0.0:4840/")
    assert any(p.endswith(":4840") for p in backend["ports"])
    assert f"opcua-certs:{env['DCMONITOR_OPCUA_CERT_DIR']}" in backend["volumes"]
    assert "opcua-certs" in c["volumes"] and backend["hostname"]


def test_compose_scale_out_profile_runs_nats_an_ingest_node_and_workers() -> None:
    """What it starts is what tests/scale_out/ runs natively: serve and worker on NATS."""
    c = _compose()
    nats, node, worker = (c["services"][k] for k in ("nats", "ingest", "worker"))
    for s in (nats, node, worker):
        assert s["profiles"] == ["scale-out"]
    assert nats["image"].startswith("nats:") and "-js" in nats["command"]
    store_dir = nats["command"][nats["command"].index("-sd") + 1]
    assert any(v == f"nats-data:{store_dir}" for v in nats["volumes"])  # file storage kept
    assert "nats-data" in c["volumes"]
    assert node["command"] == ["dcmonitor", "serve"] and worker["command"] == [
        "dcmonitor",
        "worker",
    ]
    for s in (node, worker):
        env = s["environment"]
        assert env["DCMONITOR_NATS_URL"] == "nats://nats:4222"
        assert env["DCMONITOR_DATABASE_URL"] == c["services"]["backend"]["environment"][
            "DCMONITOR_DATABASE_URL"]  # fmt: skip
        assert s["depends_on"]["db"]["condition"] == "service_healthy"
    assert worker["deploy"]["replicas"] >= 2


def _dashboard() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(
        (ROOT / "deploy/grafana/dashboards/dcmonitor.json").read_text())  # fmt: skip
    return data


def _mounted(service: dict[str, Any], inside: str) -> Path:
    """The repository folder or file a service mounts at ``inside``."""
    for v in service["volumes"]:
        parts = v.split(":")
        if parts[1] == inside:
            assert parts[0].startswith("./"), v
            return ROOT / parts[0]
    raise AssertionError(f"nothing mounted at {inside}")


def test_compose_monitoring_profile_provisions_grafana_over_prometheus() -> None:
    c = _compose()
    prom, graf = c["services"]["prometheus"], c["services"]["grafana"]
    assert prom["profiles"] == graf["profiles"] == ["monitoring"]
    config = yaml.safe_load(_mounted(prom, "/etc/prometheus/prometheus.yml").read_text())
    (job,) = config["scrape_configs"]
    assert job["static_configs"][0]["targets"] == ["backend:8000"]
    assert job["metrics_path"] == "/metrics"
    # /metrics needs a viewer token: the compose secret, where Prometheus reads it.
    assert job["authorization"]["credentials_file"] == "/run/secrets/metrics_token"
    assert prom["secrets"] == ["metrics_token"] and "metrics_token" in c["secrets"]
    provisioning = _mounted(graf, "/etc/grafana/provisioning")
    (source,) = yaml.safe_load((provisioning / "datasources/prometheus.yml").read_text())[
        "datasources"]  # fmt: skip
    assert source["url"] == "http://prometheus:9090" and source["type"] == "prometheus"
    (provider,) = yaml.safe_load((provisioning / "dashboards/dcmonitor.yml").read_text())[
        "providers"]  # fmt: skip
    dashboards = _mounted(graf, provider["options"]["path"])
    assert (dashboards / "dcmonitor.json").is_file()
    # Every panel (and the drive variable) reads the provisioned data source.
    d = _dashboard()
    uids = {p["datasource"]["uid"] for p in d["panels"]} | {
        t["datasource"]["uid"] for p in d["panels"] for t in p["targets"]}  # fmt: skip
    uids |= {v["datasource"]["uid"] for v in d["templating"]["list"]}
    assert uids == {source["uid"]}
    assert len({p["id"] for p in d["panels"]}) == len(d["panels"])


def dashboard_metrics() -> set[str]:
    """The metric names the Grafana dashboard's queries use."""
    exprs = [t["expr"] for p in _dashboard()["panels"] for t in p["targets"]]
    exprs += [v["definition"] for v in _dashboard()["templating"]["list"]]
    return {m for e in exprs for m in re.findall(r"\b(dcmonitor_[a-z0-9_]+)", e)}


def test_dockerfile_runs_as_a_user_with_a_healthcheck() -> None:
    lines = [ln.strip() for ln in (ROOT / "Dockerfile").read_text().splitlines()]
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert any(ln.startswith("HEALTHCHECK") for ln in lines)
    assert any(ln.startswith("COPY frontend") for ln in lines)
    assert lines[-1] == 'CMD ["dcmonitor", "serve"]'
    text = (ROOT / "Dockerfile").read_text()
    assert "DCMONITOR_FRONTEND_DIR=/app/frontend" in text
    # The OPC UA certificate folder exists, owned by the user (a named volume takes it over).
    assert "install -d -o dcmonitor -g dcmonitor" in text and "/home/dcmonitor/opcua" in text
    assert "DCMONITOR_OPCUA_CERT_DIR=/home/dcmonitor/opcua" in text


def _native_env(compose_env: dict[str, str], db_url: str, port: int,
                tmp: Path | None = None) -> dict[str, str]:  # fmt: skip
    env = dict(os.environ) | {k: str(v) for k, v in compose_env.items()}
    env["DCMONITOR_DATABASE_URL"] = db_url  # the compose file's db host is a container
    env["DCMONITOR_PORT"] = str(port)
    if "DCMONITOR_OPCUA_URL" in env and tmp is not None:  # a free port, a folder of the test's
        url = env["DCMONITOR_OPCUA_URL"]
        env["DCMONITOR_OPCUA_URL"] = url.replace(":4840/", f":{free_port()}/")
        env["DCMONITOR_OPCUA_CERT_DIR"] = str(tmp / "opcua")
    return env


def test_what_compose_starts_runs_natively(tmp_path: Path) -> None:
    c = _compose()
    backend = c["services"]["backend"]
    with pg_schema() as db_url:
        server = ServeProcess(tmp_path / "unused.db")  # a free port, and its token command
        env = _native_env(backend["environment"], db_url, server.port, tmp_path)
        server.env = env
        server.admin_token = server.token("admin")
        server.headers = {"authorization": f"Bearer {server.admin_token}"}
        server.http = httpx.Client(base_url=server.url, headers=server.headers, timeout=30)
        exe = Path(sys.executable).parent
        proc = subprocess.Popen([str(exe / backend["command"][0]), *backend["command"][1:]],
                                env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)  # fmt: skip
        try:
            check = [str(exe / "python") if a == "python" else a
                     for a in backend["healthcheck"]["test"][1:]]  # fmt: skip
            check = [a.replace("127.0.0.1:8000", f"127.0.0.1:{server.port}") for a in check]
            deadline = time.monotonic() + 30
            while subprocess.run(check, capture_output=True).returncode != 0:
                assert proc.poll() is None and time.monotonic() < deadline, "not healthy"
                time.sleep(0.3)
            # The simulator profile's command, with its environment, against it.
            sim = c["services"]["simulator"]
            cmd = [a.replace("http://backend:8000", server.url) for a in sim["command"]]
            cmd[cmd.index("--drives") + 1] = "2"
            sim_env = dict(os.environ) | {"DCMONITOR_TOKEN": server.admin_token}
            out = subprocess.run([str(exe / cmd[0]), *cmd[1:], "--seconds", "5"], env=sim_env,
                                 capture_output=True, text=True, timeout=60)  # fmt: skip
            assert out.returncode == 0, out.stderr
            drives = server.http.get("/api/v1/drives").json()
            assert {d["id"] for d in drives} == {"mill-1", "extruder-2"}
            est = server.http.get("/api/v1/drives/mill-1/estimate").json()
            assert est["speed_rad_s"] > 5.0  # it ran, on PostgreSQL
            # Every metric the Grafana dashboard queries is one the service exports.
            exported = {line.split("{")[0].split(" ")[0] for line in
                        server.http.get("/metrics").text.splitlines()
                        if line and not line.startswith("#")}  # fmt: skip
            used = dashboard_metrics()
            assert len(used) >= 10 and used <= exported, used - exported
            # Its OPC UA server listens, with a certificate made where the volume is.
            ua_port = int(env["DCMONITOR_OPCUA_URL"].rsplit(":", 1)[1].split("/")[0])
            socket.create_connection(("127.0.0.1", ua_port), timeout=5).close()
            assert (tmp_path / "opcua" / "server-cert.der").stat().st_size > 500
        finally:
            proc.terminate()
            proc.wait(timeout=15)
            server.http.close()
