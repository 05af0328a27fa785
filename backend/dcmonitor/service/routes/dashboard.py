"""The browser dashboard: ``frontend/`` at ``/``, and plotly.js from the plotly package.

plotly.js is the file bundled with the ``plotly`` Python package (a pinned
dependency), served locally: the dashboard needs no CDN and works on a closed
plant network.
"""

from __future__ import annotations

import logging
from pathlib import Path

import plotly
from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

log = logging.getLogger("dcmonitor.dashboard")
PLOTLY_JS = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


def default_frontend_dir() -> Path:
    """``frontend/`` of the source tree (backend/dcmonitor/service/routes -> repo root)."""
    return Path(__file__).resolve().parents[4] / "frontend"


def mount(app: FastAPI, frontend_dir: Path | None) -> None:
    """Serve the dashboard at ``/``; without its files, the API still runs (logged)."""

    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    async def plotly_js() -> FileResponse:
        return FileResponse(PLOTLY_JS, media_type="text/javascript",
                            headers={"cache-control": "public, max-age=86400"})  # fmt: skip

    root = frontend_dir or default_frontend_dir()
    if not (root / "index.html").is_file():
        log.warning("no dashboard files in %s: serving the API only", root)
        return
    app.mount("/", StaticFiles(directory=root, html=True), name="dashboard")
