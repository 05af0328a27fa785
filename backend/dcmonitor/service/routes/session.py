"""Who the presented token is: the dashboard shows the role and offers what it allows."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from dcmonitor.service.deps import PrincipalDep

router = APIRouter(prefix="/api/v1", tags=["session"])


@router.get("/whoami")
async def whoami(p: PrincipalDep) -> dict[str, Any]:
    """``token_id`` (null when anonymous read is on), ``role``, and a gateway's ``drives``."""
    return {"token_id": p.token_id, "role": p.role, "drives": sorted(p.drives)}
