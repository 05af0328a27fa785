"""Benchmarks: `make bench` (speed). Not part of `make test`."""
