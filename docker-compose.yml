# dcmonitor with PostgreSQL. Start: docker compose up -d; dashboard on http://localhost:8000/
# Admin token: docker compose exec backend dcmonitor token create --role admin
# Demo fleet:  DCMONITOR_ADMIN_TOKEN=<that token> docker compose --profile simulator up -d
# Settings: every DCMONITOR_* variable of the README can be added to backend.environment.
# OPC UA for the plant's PLCs and SCADA: opc.tcp://localhost:4840/dcmonitor (README,
# "Connecting the plant"); its certificate is kept in the opcua-certs volume.
# Grafana over the Prometheus metrics, on http://localhost:3000 (dashboard "dcmonitor"):
#   DCMONITOR_METRICS_TOKEN=<a viewer token> docker compose --profile monitoring up -d
# Scale-out (docs/scale-out.md): docker compose --profile scale-out up -d adds NATS with
# JetStream, an ingest and API node on port 8001 and two workers, on the same PostgreSQL.
name: dcmonitor

x-healthcheck: &backend-healthcheck
  test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).read() != b'ok')"]
  interval: 10s
  timeout: 3s
  start_period: 20s
  retries: 5

services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: dcmonitor
      POSTGRES_PASSWORD: ${DCMONITOR_DB_PASSWORD:-dcmonitor}
      POSTGRES_DB: dcmonitor
    volumes:
      - db-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U dcmonitor -d dcmonitor"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  backend:
    build: .
    image: dcmonitor:latest
    command: ["dcmonitor", "serve"]
    # The OPC UA certificate names the host: a fixed name keeps it valid (and trusted by
    # the plant's clients) when the container is recreated.
    hostname: dcmonitor
    depends_on:
      db:
        condition: service_healthy
    environment:
      DCMONITOR_HOST: 0.0.0.0
      DCMONITOR_PORT: "8000"
      DCMONITOR_DATABASE_URL: postgresql://dcmonitor:${DCMONITOR_DB_PASSWORD:-dcmonitor}@db:5432/dcmonitor
      DCMONITOR_OPCUA_URL: opc.tcp://0.0.0.0:4840/dcmonitor
      DCMONITOR_OPCUA_CERT_DIR: /home/dcmonitor/opcua
    volumes:
      - opcua-certs:/home/dcmonitor/opcua
    ports:
      - "${DCMONITOR_PUBLISH:-127.0.0.1:8000}:8000"
      - "${DCMONITOR_OPCUA_PUBLISH:-127.0.0.1:4840}:4840"
    healthcheck: *backend-healthcheck
    restart: unless-stopped

  simulator:
    image: dcmonitor:latest
    profiles: ["simulator"]
    command: ["dcmonitor", "fleet", "--url", "http://backend:8000", "--drives", "6"]
    depends_on:
      backend:
        condition: service_healthy
    environment:
      DCMONITOR_TOKEN: ${DCMONITOR_ADMIN_TOKEN:-}
    restart: unless-stopped

  nats:
    image: nats:2.10
    profiles: ["scale-out"]
    command: ["-js", "-sd", "/data"]
    volumes:
      - nats-data:/data
    restart: unless-stopped

  ingest:
    image: dcmonitor:latest
    profiles: ["scale-out"]
    command: ["dcmonitor", "serve"]
    depends_on:
      db:
        condition: service_healthy
      nats:
        condition: service_started
    environment: &scale-out-env
      DCMONITOR_HOST: 0.0.0.0
      DCMONITOR_PORT: "8000"
      DCMONITOR_DATABASE_URL: postgresql://dcmonitor:${DCMONITOR_DB_PASSWORD:-dcmonitor}@db:5432/dcmonitor
      DCMONITOR_NATS_URL: nats://nats:4222
    ports:
      - "${DCMONITOR_INGEST_PUBLISH:-127.0.0.1:8001}:8000"
    healthcheck: *backend-healthcheck
    restart: unless-stopped

  worker:
    image: dcmonitor:latest
    profiles: ["scale-out"]
    command: ["dcmonitor", "worker"]
    depends_on:
      db:
        condition: service_healthy
      nats:
        condition: service_started
    environment: *scale-out-env
    deploy:
      replicas: 2
    stop_grace_period: 30s  # SIGTERM hands the partitions back
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v2.53.0
    profiles: ["monitoring"]
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.retention.time=30d"]
    volumes:
      - ./deploy/prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    secrets:
      - metrics_token
    depends_on:
      backend:
        condition: service_healthy
    restart: unless-stopped

  grafana:
    image: grafana/grafana:11.1.0
    profiles: ["monitoring"]
    environment:
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/dcmonitor.json
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "${GRAFANA_PUBLISH:-127.0.0.1:3000}:3000"
    depends_on:
      - prometheus
    restart: unless-stopped

secrets:
  # A viewer token for Prometheus to scrape /metrics with:
  #   export DCMONITOR_METRICS_TOKEN=$(docker compose exec backend dcmonitor token create \
  #     --role viewer --label prometheus | tail -n 1)
  metrics_token:
    environment: DCMONITOR_METRICS_TOKEN

volumes:
  db-data:
  nats-data:
  opcua-certs:
  prometheus-data:
  grafana-data:
