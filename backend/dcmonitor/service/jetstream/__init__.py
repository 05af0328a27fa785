"""Scale-out on NATS JetStream: ingest nodes publish, workers apply, PostgreSQL keeps.

One way, as in the embedded service (``docs/scale-out.md`` has the whole picture)::

    gateway -> ingest node (auth, validation) -> stream partition (by drive)
            -> worker (owns partitions by lease; EKF, limits, alarms)
            -> PostgreSQL (history, checkpoint and stream position in one transaction)
            -> live subjects -> every API node -> browsers

- :mod:`.bus`: names, the partition of a drive, the stream and the lease bucket.
- :mod:`.stream_ingest`: the ingest node's side (a batch is acknowledged once durable
  in the stream).
- :mod:`.worker`: the worker (``dcmonitor worker``).
"""
