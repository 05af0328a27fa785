"""How the plant's systems connect: the OPC UA server's endpoint, its security and its
certificate's thumbprint (to check when a client asks to trust it)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from dcmonitor.service.deps import PrincipalDep, SettingsDep

router = APIRouter(prefix="/api/v1", tags=["plant"])


@router.get("/plant")
async def plant(p: PrincipalDep, settings: SettingsDep) -> dict[str, Any]:
    """``opcua``: ``url``, ``namespace_uri``, ``security``, ``certificate_sha1``,
    ``stale_s`` (s), ``browse_path`` and ``user``; null when the OPC UA server is off."""
    p.require_role("admin", "viewer", "anonymous")
    if not settings.opcua_url:
        return {"opcua": None}
    from dcmonitor.service.opcua.server import describe

    return {"opcua": describe(settings.opcua_url, settings.opcua_cert_dir,
                              settings.opcua_insecure, settings.opcua_stale_s)}  # fmt: skip
