"""Plants that produce gateway-style samples for tests, benchmarks and demos."""
