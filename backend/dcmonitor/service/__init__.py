"""The monitoring service: FastAPI routes, the fleet of estimators, storage. The only I/O layer."""
