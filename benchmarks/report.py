"""The accuracy study's offline HTML report: the paper's Figs. 5-12 from the simulator."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import plotly.graph_objects as go
import plotly.io as pio

if TYPE_CHECKING:
    from benchmarks.accuracy import Result, Track


def _fig(title: str, y_title: str) -> go.Figure:
    fig = go.Figure()
    fig.update_layout(title=title, xaxis_title="time, min", yaxis_title=y_title,
                      template="plotly_white", height=420)  # fmt: skip
    return fig


MAX_POINTS = 2000  # per trace: enough for the eye, and the file stays small


def _thin(y: object, stride: int) -> object:
    return y[::stride]  # type: ignore[index]


def _scenario_figs(r: Result, fig_no: str) -> list[go.Figure]:
    k = max(1, -(-r.truth_t.size // MAX_POINTS))
    t = r.truth_t[::k] / 60.0
    temp = _fig(f"{fig_no}{r.scenario}: armature temperature rise", "rise above ambient, K")
    temp.add_trace(
        go.Scatter(x=t, y=_thin(r.truth_theta, k), name="true (winding)", line={"width": 3})
    )
    speed = _fig(f"{r.scenario}: speed", "speed, rad/s")
    speed.add_trace(go.Scatter(x=t, y=_thin(r.truth_omega, k), name="true", line={"width": 3}))
    for method, tr in r.tracks.items():
        if not all(v != v for v in tr.theta[:1]):  # skip methods without a temperature
            temp.add_trace(go.Scatter(x=t, y=_thin(tr.theta, k), name=method))
        if not all(v != v for v in tr.omega[:1]):
            speed.add_trace(go.Scatter(x=t, y=_thin(tr.omega, k), name=method))
    # Scaled to the truth: a method that diverges leaves the plot (see the table).
    temp.update_yaxes(range=[-5.0, 1.3 * float(max(r.truth_theta)) + 5.0])
    speed.update_yaxes(range=[0.0, 1.2 * float(max(r.truth_omega)) + 1.0])
    return [temp, speed]


def _sensitivity_figs(r: Result, sens: dict[str, Track]) -> list[go.Figure]:
    k_all = max(1, -(-r.truth_t.size // MAX_POINTS))
    figs = []
    groups = [("Fig. 9: speed with Q11 varied", "Q11", "omega"),
              ("Fig. 10: temperature with Q22 varied", "Q22", "theta"),
              ("Fig. 11: speed with P11 varied", "P11", "omega"),
              ("Fig. 12: temperature with P22 varied", "P22", "theta")]  # fmt: skip
    for title, key, what in groups:
        fig = _fig(title + " (paper heating run)", "speed, rad/s" if what == "omega" else "rise, K")
        # Speed: the first 10 min at full resolution (the start-up); temperature: all of it.
        stop, k = (600, 1) if what == "omega" else (r.truth_t.size, k_all)
        t = r.truth_t[:stop:k] / 60.0
        truth = r.truth_omega if what == "omega" else r.truth_theta
        fig.add_trace(go.Scatter(x=t, y=truth[:stop:k], name="true", line={"width": 3}))
        for label, tr in sens.items():
            if label.startswith(key):
                fig.add_trace(go.Scatter(x=t, y=getattr(tr, what)[:stop:k], name=label))
        figs.append(fig)
    return figs


def write(path: Path, results: list[Result], sens: dict[str, Track]) -> None:
    """One self-contained HTML file (plotly.js from the plotly package, inlined once)."""
    by_name = {r.scenario: r for r in results}
    figs: list[go.Figure] = []
    numbers = {
        "paper-heating": "Figs. 5-6, ",
        "cooling-at-rest": "Fig. 7, ",
        "paper-cycle": "Fig. 8, ",
    }
    for name, r in by_name.items():
        figs += _scenario_figs(r, numbers.get(name, ""))
        if name == "paper-heating":
            figs += _sensitivity_figs(r, sens)
    parts = [pio.to_html(f, include_plotlyjs=(i == 0), full_html=False) for i, f in enumerate(figs)]
    html = ("<!doctype html><html><head><meta charset='utf-8'><title>dcmonitor accuracy study"
            "</title></head><body><h1>dcmonitor accuracy study</h1>"
            "<p>Simulated thyristor drive, 1 kHz interval-mean samples. Estimates against truth; "
            "the paper's figures reproduced from the simulator.</p>"
            + "\n".join(parts) + "</body></html>")  # fmt: skip
    path.write_text(html, encoding="utf-8")
