"""Prometheus metrics of one service instance (its own registry, not the global one).

Counters and the ingest latency histogram are updated as batches come in; the
per-drive gauges (temperature, speed, time to limit, estimate age, active
alarms) are read from the fleet at each scrape, so they are never stale.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

#: Why a batch was refused, as the ``reason`` label.
REASONS = ("invalid", "time_went_back", "unknown_drive", "forbidden", "storage", "too_large")
#: A webhook delivery attempt's outcome, as the ``outcome`` label.
WEBHOOK_OUTCOMES = ("delivered", "retrying", "expired")


class Metrics:
    def __init__(
        self, fleet_view: Callable[[], Iterable[tuple[str, Any, int, int | None]]]
    ) -> None:
        """``fleet_view()`` yields (drive id, Estimate or None, active alarm count, numeric
        resets of its filter or None where another process owns it)."""
        self.registry = CollectorRegistry(auto_describe=True)
        self.samples = Counter("dcmonitor_samples_ingested", "samples applied (va, ia pairs)",
                               registry=self.registry)  # fmt: skip
        self.batches = Counter("dcmonitor_batches_ingested", "batches applied",
                               ["transport"], registry=self.registry)  # fmt: skip
        self.duplicates = Counter("dcmonitor_batches_duplicate",
                                  "batches acknowledged again, not applied (a retry)",
                                  registry=self.registry)  # fmt: skip
        self.rejected = Counter("dcmonitor_batches_rejected", "batches refused, by reason",
                                ["reason"], registry=self.registry)  # fmt: skip
        self.latency = Histogram(
            "dcmonitor_ingest_latency_seconds",
            "time from a batch's arrival to its ack, s",
            buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5),
            registry=self.registry,
        )
        self.webhooks = Counter("dcmonitor_webhook_attempts",
                                "webhook delivery attempts, by outcome (delivered, retrying, "
                                "expired)", ["outcome"], registry=self.registry)  # fmt: skip
        for reason in REASONS:
            self.rejected.labels(reason)  # exported at 0 from the start
        for outcome in WEBHOOK_OUTCOMES:
            self.webhooks.labels(outcome)
        self.registry.register(_FleetCollector(fleet_view))

    def ingested(self, duplicate: bool, samples: int, transport: str, seconds: float) -> None:
        """One batch acknowledged: applied (or, in scale-out, stored in the stream), or a
        duplicate; ``seconds`` from its arrival to its ack."""
        if duplicate:
            self.duplicates.inc()
        else:
            self.samples.inc(samples)
            self.batches.labels(transport).inc()
        self.latency.observe(seconds)

    def counter_samples(self) -> list[list[Any]]:
        """``[name, labels, value]`` of every counter and histogram sample (``_created``
        left out): what another process of a sharded service adds to its own."""
        out: list[list[Any]] = []
        for metric in (
            self.samples,
            self.batches,
            self.duplicates,
            self.rejected,
            self.latency,
            self.webhooks,
        ):
            for fam in metric.collect():
                out.extend([x.name, x.labels, x.value] for x in fam.samples
                           if not x.name.endswith("_created"))  # fmt: skip
        return out

    def exposition(self, others: list[list[Any]] | None = None) -> bytes:
        """The text format; with ``others`` (:meth:`counter_samples` of the other processes
        of a sharded service) the counters are the whole service's."""
        if not others:
            return generate_latest(self.registry)
        summed: dict[tuple[str, tuple[tuple[str, str], ...]], float] = {}
        for name, labels, value in others:
            key = (name, tuple(sorted(labels.items())))
            summed[key] = summed.get(key, 0.0) + value
        total = CollectorRegistry(auto_describe=False)
        total.register(_Summed(self.registry, summed))
        return generate_latest(total)


class _Summed(Collector):
    """``registry``'s families with the other processes' counter values added."""

    def __init__(self, registry: CollectorRegistry,
                 summed: dict[tuple[str, tuple[tuple[str, str], ...]], float]) -> None:  # fmt: skip
        self._registry, self._summed = registry, summed

    def describe(self) -> list[Any]:
        return []

    def collect(self) -> Iterator[Any]:
        left = dict(self._summed)
        for fam in self._registry.collect():
            if fam.type not in ("counter", "histogram"):
                yield fam
                continue
            fam.samples = [x._replace(value=x.value + left.pop(
                (x.name, tuple(sorted(x.labels.items()))), 0.0)) for x in fam.samples]  # fmt: skip
            for (name, labels), value in list(left.items()):  # label values only elsewhere
                if name.startswith(fam.name + "_"):
                    fam.add_sample(name, dict(labels), value)
                    del left[(name, labels)]
            yield fam


class _FleetCollector(Collector):
    def __init__(self, view: Callable[[], Iterable[tuple[str, Any, int, int | None]]]) -> None:
        self._view = view

    def describe(self) -> list[Any]:
        return []  # collected at scrape time only

    def collect(self) -> Iterator[GaugeMetricFamily | CounterMetricFamily]:
        now = time.time()
        fams = {
            "temp": GaugeMetricFamily("dcmonitor_armature_temperature_celsius",
                                      "estimated armature temperature, degC", labels=["drive"]),
            "rise": GaugeMetricFamily("dcmonitor_temperature_rise_kelvin",
                                      "estimated rise above ambient, K", labels=["drive"]),
            "speed": GaugeMetricFamily("dcmonitor_speed_rad_per_second",
                                       "estimated speed, rad/s", labels=["drive"]),
            "current": GaugeMetricFamily("dcmonitor_current_rms_amperes",
                                         "RMS armature current over ~1 s, A", labels=["drive"]),
            "cont": GaugeMetricFamily("dcmonitor_continuous_current_limit_amperes",
                                      "continuous thermal current limit, A", labels=["drive"]),
            "ttl": GaugeMetricFamily("dcmonitor_time_to_limit_seconds",
                                     "time to the trip temperature at the present current, s "
                                     "(+Inf: never)", labels=["drive"]),
            "age": GaugeMetricFamily("dcmonitor_estimate_age_seconds",
                                     "service time minus the estimate's time, s",
                                     labels=["drive"]),
            "observed": GaugeMetricFamily("dcmonitor_observable",
                                          "1 if the temperature is observed, 0 if predicted",
                                          labels=["drive"]),
            "plausible": GaugeMetricFamily("dcmonitor_data_plausible",
                                           "1 if the samples are plausible, 0 if flagged "
                                           "implausible (the estimate held as a prediction)",
                                           labels=["drive"]),
            "alarms": GaugeMetricFamily("dcmonitor_active_alarms", "active alarms",
                                        labels=["drive"]),
        }  # fmt: skip
        resets = CounterMetricFamily(
            "dcmonitor_numeric_resets",
            "EKF steps undone because the state or covariance would not be finite (the "
            "covariance then starts again), per drive, since this process took it on; 0 on "
            "every healthy drive",
            labels=["drive"],
        )
        for drive_id, est, n_alarms, n_resets in self._view():
            fams["alarms"].add_metric([drive_id], n_alarms)
            if n_resets is not None:
                resets.add_metric([drive_id], n_resets)
            if est is None:
                continue
            ttl = est.limits.time_to_limit_s
            for key, value in (
                ("temp", est.temperature_c), ("rise", est.temperature_rise_k),
                ("speed", est.speed_rad_s), ("current", est.current_rms_a),
                ("cont", est.limits.continuous_current_a),
                ("ttl", math.inf if ttl is None else ttl), ("age", now - est.t),
                ("observed", 1.0 if est.observable else 0.0),
                ("plausible", 1.0 if est.data_quality.plausible else 0.0),
            ):  # fmt: skip
                fams[key].add_metric([drive_id], value)
        yield from fams.values()
        yield resets
