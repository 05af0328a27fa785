"""Service settings: environment (``DCMONITOR_*``), an optional JSON config file, defaults.

Precedence: keyword arguments, then the environment, then the file named by
``DCMONITOR_CONFIG_FILE``, then the defaults, which work with no configuration
at all (an SQLite file under ``./data/``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from pydantic import Field
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="DCMONITOR_", extra="forbid")

    host: str = Field("127.0.0.1", description="bind address")
    port: int = Field(8000, ge=0, le=65535, description="TCP port")
    database_url: str = Field(
        "sqlite:///data/dcmonitor.db",
        description="sqlite:///PATH (relative to the cwd) or postgresql://USER@HOST:PORT/DB",
    )
    history_retention_days: float = Field(
        30.0, gt=0, description="history rows at full resolution are kept this long, days"
    )
    rollup_retention_days: float = Field(
        730.0, gt=0, description="the 10 s rollup (long spans) is kept this long, days"
    )
    history_resolution_s: float = Field(1.0, gt=0, le=3600, description="history row spacing, s")
    waveform_buffer_s: float = Field(0.2, gt=0, le=10, description="raw waveform kept, s")
    raw_buffer_s: float = Field(
        600.0,
        ge=0,
        le=7200,
        description="raw samples each drive keeps in memory for commissioning from its own "
        "data, s (float32: about 4.8 MB per drive for 600 s at 1 kHz; 0: none)",
    )
    max_batch_samples: int = Field(100_000, gt=0, description="longest accepted batch, samples")
    live_interval_s: float = Field(
        0.5, gt=0, le=10, description="live push: at most one message per browser per this, s"
    )
    frontend_dir: Path | None = Field(
        None, description="the dashboard's files (default: frontend/ of the source tree)"
    )
    hot_start_rise_k: float | None = Field(
        None,
        ge=0,
        le=300,
        description="a drive without a usable checkpoint starts this far above ambient, K "
        "(default: its warning threshold)",
    )
    anonymous_read: bool = Field(
        False, description="let requests without a token read (a closed plant network only)"
    )
    rate_limit_per_s: float = Field(
        5000.0,
        gt=0,
        description="requests/s per token, sustained (a gateway of 1000 drives "
        "sends 1000/s at one batch a second each)",
    )
    rate_limit_burst: float = Field(10000.0, ge=1, description="requests per token in a burst")
    max_body_bytes: int = Field(16 * 2**20, gt=0, description="largest HTTP request body, bytes")
    ws_max_message_bytes: int = Field(
        16 * 2**20, gt=0, description="largest WebSocket message, bytes (close 1009 above)"
    )
    ws_deflate: bool = Field(
        False,
        description="offer permessage-deflate on the WebSockets: a 1000-sample batch's 16 kB "
        "frame shrinks to about 7 kB, for server CPU (measured in the README) that a plant "
        "network's bandwidth seldom needs",
    )
    allowed_origins: list[str] = Field(
        default_factory=list,
        description="browser origins allowed on the WebSockets besides the service's own",
    )
    mqtt_url: str | None = Field(
        None, description="MQTT ingest: mqtt://[user:password@]host[:port] (off if unset)"
    )
    mqtt_topic: str = Field(
        "dcmonitor/+/samples", description="MQTT ingest topic; '+' is the drive id"
    )
    access_log: bool = Field(False, description="log every request (costs ingest throughput)")
    workers: int = Field(
        0, ge=0, le=256,
        description="embedded mode: processes sharing the drives, each on a core (0, the "
        "default: one per core this process may use, its affinity and CPU quota; 1: a single "
        "process). Scale-out nodes are one process each",
    )  # fmt: skip
    nats_url: str | None = Field(
        None,
        description="scale-out: nats://HOST:PORT of a NATS server with JetStream. Set, "
        "`dcmonitor serve` is an ingest and API node that publishes batches to the stream "
        "(acknowledged once durable there) and `dcmonitor worker` applies them; the store "
        "must then be PostgreSQL. Unset: the embedded single process",
    )
    partitions: int = Field(
        16, ge=1, le=4096, description="scale-out: stream partitions (drives hash onto them)"
    )
    lease_s: float = Field(
        6.0, gt=0.5, le=300, description="scale-out: a worker's lease on a partition, s"
    )
    stream_replicas: int = Field(1, ge=1, le=5, description="scale-out: stream replicas")
    stream_max_age_days: float = Field(
        7.0, gt=0, description="scale-out: batches are kept in the stream this long, days"
    )
    opcua_url: str | None = Field(
        None,
        description="OPC UA server for PLCs and SCADA: opc.tcp://HOST:PORT/PATH to listen on, "
        "e.g. opc.tcp://0.0.0.0:4840/dcmonitor (off if unset)",
    )
    opcua_cert_dir: Path = Field(
        Path("data/opcua"),
        description="where the OPC UA application certificate and key are made and kept "
        "(relative to the cwd)",
    )
    opcua_insecure: bool = Field(
        False,
        description="also offer an OPC UA endpoint without security (None): signing and "
        "encryption are then up to the network. Off: Basic256Sha256 Sign & Encrypt only",
    )
    opcua_stale_s: float = Field(
        10.0, gt=0, le=3600,
        description="a drive whose newest estimate is older than this has its OPC UA values "
        "marked BadNoCommunication, s",
    )  # fmt: skip
    webhook_timeout_s: float = Field(
        10.0, gt=0, le=300, description="a webhook receiver must answer within this, s"
    )
    webhook_expire_s: float = Field(
        86400.0, gt=0, description="an alarm change's delivery is retried this long, s"
    )
    webhook_retry_base_s: float = Field(
        1.0, gt=0, le=3600, description="delay after a failed delivery, doubling each time, s"
    )
    webhook_retry_max_s: float = Field(
        600.0, gt=0, description="the longest delay between two attempts of a delivery, s"
    )
    config_file: Path | None = Field(None, description="optional JSON file with these settings")

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return init_settings, env_settings, _JsonFileSource(settings_cls)

    def check_database_url(self) -> None:
        """``ValueError`` naming the field unless it is ``sqlite:///PATH`` or PostgreSQL's."""
        u = self.database_url
        if not (u.startswith(SQLITE_PREFIX) or u.startswith(POSTGRES_PREFIXES)):
            raise ValueError(f"database_url: expected {SQLITE_PREFIX}PATH or "
                             f"postgresql://USER@HOST:PORT/DB ({u})")  # fmt: skip

    def check_opcua(self) -> None:
        """``ValueError`` naming the field unless ``opcua_url`` is ``opc.tcp://HOST:PORT[/PATH]``."""
        if self.opcua_url is None:
            return
        try:
            u = urlsplit(self.opcua_url)
            port = u.port
        except ValueError as e:
            raise ValueError(f"opcua_url: {e} ({self.opcua_url})") from None
        if u.scheme != "opc.tcp" or not u.hostname or port is None:
            raise ValueError("opcua_url: expected opc.tcp://HOST:PORT[/PATH], e.g. "
                             f"opc.tcp://0.0.0.0:4840/dcmonitor ({self.opcua_url})")  # fmt: skip

    def check_scale_out(self) -> None:
        """``ValueError`` naming the field unless scale-out is configured whole: a NATS URL
        and a PostgreSQL store (every node and worker must share it)."""
        if self.nats_url is None:
            raise ValueError("nats_url: scale-out needs DCMONITOR_NATS_URL=nats://HOST:PORT")
        if not self.nats_url.startswith(("nats://", "tls://")):
            raise ValueError(f"nats_url: expected nats://HOST:PORT ({self.nats_url})")
        if not self.database_url.startswith(POSTGRES_PREFIXES):
            raise ValueError("database_url: scale-out needs the shared PostgreSQL store, "
                             f"not {self.database_url}")  # fmt: skip


SQLITE_PREFIX = "sqlite:///"
POSTGRES_PREFIXES = ("postgresql://", "postgres://")


class _JsonFileSource(PydanticBaseSettingsSource):
    """Settings from the JSON file named by DCMONITOR_CONFIG_FILE, if any."""

    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:
        return None, field_name, False

    def __call__(self) -> dict[str, Any]:
        path = os.environ.get("DCMONITOR_CONFIG_FILE")
        if not path:
            return {}
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            raise ValueError(f"config_file: {path} must hold a JSON object")
        return data
