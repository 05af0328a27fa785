# dcmonitor: the service (API, dashboard, live push). Build: docker build -t dcmonitor .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin dcmonitor \
    && install -d -o dcmonitor -g dcmonitor /home/dcmonitor/data /home/dcmonitor/opcua

# Dependencies first (pinned in pyproject.toml), so that code changes rebuild fast.
COPY pyproject.toml README.md ./
COPY backend ./backend
RUN pip install .
COPY frontend ./frontend

USER dcmonitor
ENV DCMONITOR_HOST=0.0.0.0 \
    DCMONITOR_PORT=8000 \
    DCMONITOR_FRONTEND_DIR=/app/frontend \
    DCMONITOR_DATABASE_URL=sqlite:////home/dcmonitor/data/dcmonitor.db \
    DCMONITOR_OPCUA_CERT_DIR=/home/dcmonitor/opcua
# 4840: the OPC UA server, when DCMONITOR_OPCUA_URL switches it on.
EXPOSE 8000 4840
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=5 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).read() != b'ok')"]
CMD ["dcmonitor", "serve"]
