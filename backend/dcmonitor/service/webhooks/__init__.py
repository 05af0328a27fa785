"""Alarm notifications by webhook: ``signing`` (pure: signatures and retry delays) and
``dispatcher`` (delivers the store's outbox, off the ingest path)."""
