"""The checkpoint committed with every batch: a drive's whole runtime state as JSON-able
data, and back (restart, failover, a failed batch undone)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dcmonitor.estimation.estimator import DriveEstimator

if TYPE_CHECKING:
    from dcmonitor.service.runtime import DriveRuntime


def compose(rt: DriveRuntime) -> dict[str, Any]:
    """The estimator's snapshot (its state vectors as numpy copies) with the cooling
    detector's (``"cooling"``), the cold calibrator's (``"cold"``), the Ra0 in use
    (``"ra0"``: a calibration is committed with the batch that made it, even if the
    drive's record is not updated yet) and the estimate's mean current."""
    snap = rt.estimator.snapshot(arrays=True)
    if rt.cooling is not None:
        snap["cooling"] = rt.cooling.snapshot()
    if rt.refiner is not None:
        snap["refinement"] = rt.refiner.snapshot()
    snap["cold"] = rt.cold.snapshot()
    snap["ra0"] = {"Ra0": rt.config.motor.Ra0,
                   "ra0_relative_sd": rt.config.estimator.ra0_relative_sd,
                   "replaced": rt.ra0_replaced}  # fmt: skip
    snap["mean_current_a"] = rt.mean_current_a  # the estimate's, A
    return snap


def for_estimator(snap: dict[str, Any], estimator: DriveEstimator) -> dict[str, Any]:
    """``snap`` as ``estimator`` can restore it: a snapshot of another model order keeps
    its time, temperature and ambient, and starts the rest afresh."""
    if snap.get("states") == estimator.settings.states:
        return snap
    fresh = estimator.snapshot()
    fresh["carry"] = snap["carry"]
    fresh["x"][2] = snap["x"][2]
    fresh["ambient_c"] = snap["ambient_c"]
    return fresh


def resume(rt: DriveRuntime, snap: dict[str, Any]) -> None:
    """Restore a :func:`compose` (one without a detector's state keeps a fresh one; one of
    another model order keeps the temperature, :func:`for_estimator`)."""
    rt.estimator.restore(for_estimator(snap, rt.estimator), other_parameters=True)
    if rt.cooling is not None and isinstance(snap.get("cooling"), dict):
        rt.cooling.restore(snap["cooling"])
    if rt.refiner is not None and isinstance(snap.get("refinement"), dict):
        rt.refiner.restore(snap["refinement"])
        rt.apply_refinement()
    if isinstance(snap.get("cold"), dict):
        rt.cold.restore(snap["cold"], rt.config.motor, rt.config.estimator)
    mean = snap.get("mean_current_a")  # absent from older checkpoints
    rt.mean_current_a = float(mean) if isinstance(mean, int | float) else None


def adopt_ra0(rt: DriveRuntime, snap: dict[str, Any]) -> bool:
    """A checkpoint with another Ra0 than the record (a calibration whose record update
    was lost): take the checkpoint's. True if the configuration changed."""
    ra0 = snap.get("ra0")
    if not isinstance(ra0, dict) or float(ra0["Ra0"]) == rt.config.motor.Ra0:
        return False
    if ra0.get("replaced") is None or float(ra0["replaced"]) != rt.config.motor.Ra0:
        return False  # the record was changed on purpose (a PATCH) since
    motor = rt.config.motor.model_copy(update={"Ra0": float(ra0["Ra0"])})
    settings = rt.config.estimator.model_copy(
        update={"ra0_relative_sd": float(ra0["ra0_relative_sd"])})  # fmt: skip
    rt.config = rt.config.model_copy(update={"motor": motor, "estimator": settings})
    rt.estimator = DriveEstimator(motor, settings, ambient_c=rt.config.ambient_c)
    rt.follow_motor()
    return True
