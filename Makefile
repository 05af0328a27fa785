# dcmonitor — the two commands: `make test`, `make run` (once the service exists).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# The browser tests drive Debian's Chromium (never a downloaded browser build).
CHROMIUM := /usr/bin/chromium
NATS_SERVER := /usr/sbin/nats-server
WRK := /usr/bin/wrk
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: test run lint typecheck pytest bench accuracy commissioning clean services

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# Reinstall whenever the dependency pins change.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

test: $(STAMP) lint typecheck pytest

lint: $(STAMP)
	$(BIN)/ruff check backend tests benchmarks
	$(BIN)/ruff format --check backend tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy

$(CHROMIUM):
	DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y chromium || \
	  ($(SUDO) apt-get update && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y chromium)

# The local servers the tests run against, started if they are down: PostgreSQL (the
# storage suite) and Mosquitto (MQTT ingest).
services:
	@pg_isready -q -h 127.0.0.1 -p 5432 || \
	  $(SUDO) pg_ctlcluster --skip-systemctl-redirect $$(ls /etc/postgresql) main start
	@for i in $$(seq 30); do pg_isready -q -h 127.0.0.1 -p 5432 && exit 0; sleep 1; done; \
	  echo "PostgreSQL on 127.0.0.1:5432 did not come up" >&2; exit 1
	@bash -c '</dev/tcp/127.0.0.1/1883' 2>/dev/null || \
	  $(SUDO) mosquitto -d -c /etc/mosquitto/mosquitto.conf
	@for i in $$(seq 30); do bash -c '</dev/tcp/127.0.0.1/1883' 2>/dev/null && exit 0; \
	  sleep 1; done; echo "Mosquitto on 127.0.0.1:1883 did not come up" >&2; exit 1

# The scale-out tests start nats-servers of their own (Debian's, as on the machine).
$(NATS_SERVER):
	DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y nats-server || \
	  ($(SUDO) apt-get update && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y nats-server)

pytest: $(STAMP) $(CHROMIUM) $(NATS_SERVER) services
	$(BIN)/pytest

# The service on the embedded default (SQLite under ./data/) with a simulated fleet.
run: $(STAMP)
	$(BIN)/dcmonitor demo

# The ingest benchmark's load comes from wrk (Debian's), as issue 13 measures it.
$(WRK):
	DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y wrk || \
	  ($(SUDO) apt-get update && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y wrk)

bench: $(STAMP) $(WRK)
	$(BIN)/python -m benchmarks.run

accuracy: $(STAMP)
	$(BIN)/python -m benchmarks.accuracy

# The identifier on simulated commissioning tests of the held-out plant family.
commissioning: $(STAMP)
	$(BIN)/python -m benchmarks.commissioning

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
