"""`make run`'s simulated fleet shows the mission in its first minutes: the extruder's duty
is erratic from the start, and the press's forecast turns from safe to trip (judged here
offline, on the plant's own truth, with the forecast the service runs)."""

from __future__ import annotations

import numpy as np

from dcmonitor.physics.duty import DutyProfile, forecast
from dcmonitor.simulation.gateway import DEMO_MOTOR, demo_fleet
from dcmonitor.simulation.plant import Converter, PlantParameters
from dcmonitor.simulation.simulator import simulate

WARNING_K, TRIP_K = 80.0, 105.0  # the demo drives' default limits, K


def test_the_extruder_changes_setpoint_and_load_every_20_to_90_s_from_the_start() -> None:
    extruder = next(d for d in demo_fleet(7) if d.id.startswith("extruder"))
    starts = np.array([s.start_s for s in extruder.segments if s.start_s < 1800.0])
    assert starts[0] == 0.0
    gaps = np.diff(starts)
    assert gaps.min() >= 20.0 and gaps.max() <= 90.0
    assert (starts < 300.0).sum() >= 4  # four or more changes in the first 5 min
    running = [s for s in extruder.segments[:20] if s.enabled]
    assert len({round(s.speed_ref_rad_s) for s in running}) >= 5  # and they differ


def test_the_press_forecast_turns_from_safe_to_trip_within_minutes() -> None:
    press = next(d for d in demo_fleet(7) if d.id.startswith("press"))
    plant = PlantParameters(motor=press.motor, converter=Converter(choke_h=press.choke_h))
    sim = simulate(plant, press.segments, 8 * 60.0, seed=3)
    t = sim.truth_column("t")
    i_rms, w, rise = (sim.truth_column(c) for c in ("ia_rms", "omega", "theta_w"))

    def at(minute: float) -> float:
        """The forecast's time to trip at ``minute``, from the last 10 min (or less)."""
        k = int(np.searchsorted(t, minute * 60.0))
        lo = max(0, k - 600)
        duty = DutyProfile.from_samples(t[lo:k], i_rms[lo:k], w[lo:k])
        return forecast(press.motor, duty, float(rise[k]), WARNING_K, TRIP_K).time_to_trip_s

    assert at(1.5) == float("inf")  # safe at first
    assert at(6.0) < 4 * 3600.0  # minutes after its duty grew, it trips at that duty ...
    assert float(rise[int(np.searchsorted(t, 6 * 60.0))]) < 20.0  # long before it would
    assert float(w[60:].min()) > 45.0  # (a press that keeps its speed: it does not stall)
    assert press.motor.H > 10 * DEMO_MOTOR.H  # (an hour's thermal time constant)
