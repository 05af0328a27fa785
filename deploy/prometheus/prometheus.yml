# Prometheus for docker-compose's "monitoring" profile: scrapes the backend's /metrics
# with a viewer token (the compose secret metrics_token, from DCMONITOR_METRICS_TOKEN).
global:
  scrape_interval: 10s
  evaluation_interval: 10s

scrape_configs:
  - job_name: dcmonitor
    metrics_path: /metrics
    authorization:
      type: Bearer
      credentials_file: /run/secrets/metrics_token
    static_configs:
      - targets: ["backend:8000"]
