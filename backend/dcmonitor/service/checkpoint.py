"""The checkpoint committed with every batch: a drive's whole runtime state as JSON-able
data, and back (restart, failover, a failed batch undone)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dcmonitor.estimation.estimator import DriveEstimator

if TYPE_CHECKING:
    from dcmonitor.service.runtime import DriveRuntime
    from dcmonitor.service.schemas import DriveConfig


def compose(rt: DriveRuntime, cold: bool = True) -> dict[str, Any]:
    """The estimator's snapshot (its state vectors as numpy copies) with the cooling
    detector's (``"cooling"``), the cold calibrator's (``"cold"``; not with ``cold``
    False, for a caller that copies the calibrator itself), the Ra0 in use (``"ra0"``: a
    calibration is committed with the batch that made it, even if the drive's record is
    not updated yet) and the estimate's mean current."""
    snap = rt.estimator.snapshot(arrays=True)
    if rt.cooling is not None:
        snap["cooling"] = rt.cooling.snapshot()
    if rt.refiner is not None:
        snap["refinement"] = rt.refiner.snapshot()
    if cold:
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


def with_calibration(config: DriveConfig, ra0_ohm: float, ra0_relative_sd: float,
                     replaced_ohm: float | None) -> DriveConfig | None:  # fmt: skip
    """``config`` with a calibration's Ra0 (ohm) and its ``ra0_relative_sd``, where it
    still holds the Ra0 the calibration replaced (the record missed the calibration, or
    was changed from a copy read before it); None where it holds another Ra0 (changed
    on purpose since, a PATCH) or the calibrated one already."""
    if replaced_ohm is None or config.motor.Ra0 != replaced_ohm or ra0_ohm == replaced_ohm:
        return None
    motor = config.motor.model_copy(update={"Ra0": ra0_ohm})
    settings = config.estimator.model_copy(update={"ra0_relative_sd": ra0_relative_sd})
    return config.model_copy(update={"motor": motor, "estimator": settings})


def adopt_ra0(rt: DriveRuntime, snap: dict[str, Any]) -> bool:
    """A checkpoint with another Ra0 than the record (a calibration whose record update
    was lost): take the checkpoint's. True if the configuration changed."""
    ra0 = snap.get("ra0")
    if not isinstance(ra0, dict):
        return False
    replaced = ra0.get("replaced")
    config = with_calibration(rt.config, float(ra0["Ra0"]), float(ra0["ra0_relative_sd"]),
                              None if replaced is None else float(replaced))  # fmt: skip
    if config is None:
        return False
    rt.config = config
    rt.estimator = DriveEstimator(config.motor, config.estimator, ambient_c=config.ambient_c)
    rt.follow_motor()
    return True
