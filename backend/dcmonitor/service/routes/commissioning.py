"""Commissioning a drive's motor: fit uploaded test recordings, apply the proposal."""

from __future__ import annotations

import anyio
from fastapi import APIRouter
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from dcmonitor.service.commissioning import (
    ApplyRequest,
    CommissioningRequest,
    Proposal,
    RequestError,
    propose,
    span_recording,
)
from dcmonitor.service.deps import ConfigurableDriveDep, FleetDep, PrincipalDep
from dcmonitor.service.raw_buffer import SpanError
from dcmonitor.service.routes.drives import drive_out
from dcmonitor.service.schemas import Drive, field_errors

router = APIRouter(prefix="/api/v1/drives", tags=["commissioning"])


def _invalid(e: RequestError) -> RequestValidationError:
    return RequestValidationError(
        [{"type": "value_error", "loc": e.loc, "msg": str(e), "input": None}]
    )


@router.post("/{drive_id}/commissioning/proposal")
async def commissioning_proposal(
    drive: ConfigurableDriveDep, body: CommissioningRequest, fleet: FleetDep
) -> Proposal:
    """Fit the uploaded tests (standstill steps: Ra0, La; no-load run-up and coast-down:
    ke, J, b; heat runs: k0, kT, k_ir, H) from the drive's motor or the nameplate's priors.
    Nothing changes until the proposal is applied. A test that cannot determine a
    parameter is refused (422 naming the test and what it lacks)."""
    spans = {}
    for k, up in enumerate(body.tests):
        if up.span is not None:
            try:
                t, va, ia = await fleet.raw_window(drive.drive_id, up.span.start, up.span.end)
            except SpanError as e:
                loc = ("body", "tests", k, "span") + (() if e.field == "span" else (e.field,))
                raise _invalid(RequestError(loc, str(e))) from None
            try:
                spans[k] = span_recording(up, t, va, ia, k)
            except RequestError as e:
                raise _invalid(e) from None
    try:
        return await anyio.to_thread.run_sync(propose, drive.config.motor, body, spans)
    except RequestError as e:
        raise _invalid(e) from None


@router.get("/{drive_id}/commissioning/raw")
async def commissioning_raw(drive: ConfigurableDriveDep,
                            fleet: FleetDep) -> dict[str, float | None]:  # fmt: skip
    """Which span of the drive's own raw samples the service still holds (epoch s; nulls
    when none): a test fitted from a span must lie in it."""
    held = (await fleet.held(drive.drive_id))["raw"]
    return {
        "start": held[0] if held else None,
        "end": held[1] if held else None,
        "keeps_s": drive.raw.span_s,
    }


@router.post("/{drive_id}/commissioning/apply")
async def commissioning_apply(
    drive: ConfigurableDriveDep, body: ApplyRequest, fleet: FleetDep, who: PrincipalDep
) -> Drive:
    """Configure the drive with ``motor`` (an admin's confirmation of a proposal); the
    thermal memory carries over and a ``commissioned`` event records every changed field
    as ``[old, new]`` with the uncertainty and note. An uncertainty of ``Ra0`` becomes the
    estimator's ``ra0_relative_sd`` (at least 0.005): the temperature's reported standard
    deviation includes it, and a cold-start calibration may correct up to 2.5 of it."""
    try:
        rec = await fleet.commission(drive.drive_id, body.motor, body.uncertainty, body.note,
                                     who.key)  # fmt: skip
    except ValidationError as e:  # the motor does not fit the rest (e.g. its ambient)
        raise RequestValidationError(field_errors(e, ("body",))) from None
    return drive_out(rec)
