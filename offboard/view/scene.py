"""What the operator's view shows, as Rerun entities: one tree per robot.

:class:`Scene` turns each decoded message into log calls on a
``rerun.RecordingStream``, timed on the view's wall clock (the ``time`` timeline: the
robots' monotonic clocks do not compare). Per robot ``<id>``:

| entity | archetype | from |
|---|---|---|
| ``<id>/camera`` | EncodedImage (the JPEG as sent) | Snapshot |
| ``<id>/camera/<object>`` | the blob drawn on the frame (below) | Snapshot ``obs`` |
| ``<id>/q`` | BarChart, one bar per action | Snapshot ``q`` |
| ``<id>/step`` | TextDocument: mode, model, action (v, phi), state, Q | Snapshot ``obs`` |
| ``<id>/mu/<object>`` | Scalars, one series per canonical state | Snapshot ``mu`` |
| ``<id>/telemetry/<field>`` | Scalars (:data:`TELEMETRY_SERIES`) | Telemetry |
| ``<id>/health`` | TextLog: mode, model, camera, link, stop reason | Telemetry |
| ``<id>/events`` | TextLog: each referee event and its reward | RefereeEvent |

Blobs: the ball is a point, the goal its outline, a line its segment, another robot its
plate's box. The plate's features are its centre x, width and height (its y is not a
feature, docs/WIRE.md §4), so the box is drawn at the image's middle height. Each robot
gets a column of the layout (camera, step, Q, states, telemetry, events) when its first
message comes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.messages import RefereeEvent, Telemetry
from cvarl.shared.snapshot import Snapshot

__all__ = ["BLOB_COLORS", "TELEMETRY_SERIES", "Scene"]

#: The colour each kind of blob is drawn in (RGB): none of the field's own colours.
BLOB_COLORS = {
    "ball": (255, 0, 255),
    "goal": (0, 255, 255),
    "line": (255, 255, 0),
    "robot": (255, 64, 64),
}
#: The Telemetry fields shown as series.
TELEMETRY_SERIES = (
    "loop_hz",
    "loop_ms_median",
    "loop_ms_p99",
    "spool_records",
    "rejected_messages",
)
_MARKER_UI_POINTS = 6.0


class Scene:
    """Log a fleet's snapshots, telemetry and referee events to one Rerun recording.

    Args:
        recording: The ``rerun.RecordingStream`` to log to.
        clock: Wall clock in seconds (the ``time`` timeline).
    """

    def __init__(self, recording: Any, clock: Callable[[], float] = time.time) -> None:
        import rerun as rr

        self._rr = rr
        self._rec = recording
        self._clock = clock
        self._health: dict[str, tuple[object, ...]] = {}
        self._robots: list[str] = []
        #: Messages shown, by kind (``snapshot``, ``telemetry``, ``referee``).
        self.shown = {"snapshot": 0, "telemetry": 0, "referee": 0}

    def _now(self, robot: str) -> None:
        """Time what follows now, and lay out a robot's column on its first message."""
        self._rec.set_time("time", timestamp=self._clock())
        if robot not in self._robots:
            self._robots.append(robot)
            self._rec.send_blueprint(self._layout(), make_active=True)

    def _layout(self) -> Any:
        """Return the blueprint: one column per robot, in the order they were first seen."""
        import rerun.blueprint as rrb

        columns = [
            rrb.Vertical(
                rrb.Spatial2DView(origin=f"{rid}/camera", name=f"{rid} camera"),
                rrb.Horizontal(
                    rrb.TextDocumentView(origin=f"{rid}/step", name=f"{rid} step"),
                    rrb.BarChartView(origin=f"{rid}/q", name=f"{rid} Q per action"),
                ),
                rrb.TimeSeriesView(origin=f"{rid}/mu", name=f"{rid} canonical states"),
                rrb.TimeSeriesView(origin=f"{rid}/telemetry", name=f"{rid} telemetry"),
                rrb.TextLogView(
                    origin=f"{rid}",
                    contents=[f"{rid}/health", f"{rid}/events"],
                    name=f"{rid} health and referee",
                ),
                row_shares=[4, 2, 2, 2, 2],
            )
            for rid in self._robots
        ]
        return rrb.Blueprint(rrb.Horizontal(*columns), collapse_panels=True)

    def _log(self, path: str, entity: Any) -> None:
        self._rec.log(path, entity)

    def snapshot(self, snap: Snapshot) -> None:
        """Show a snapshot: the frame, its blobs, the step, Q and the canonical states."""
        rr, rid = self._rr, snap.robot
        self._now(rid)
        self._log(f"{rid}/camera", rr.EncodedImage(contents=snap.jpeg, media_type="image/jpeg"))
        for name, obj in snap.obs.objects.items():
            path = f"{rid}/camera/{name}"
            if obj.y is None:
                self._log(path, rr.Clear(recursive=False))
                continue
            self._log(path, self._blob(obj.kind, np.asarray(obj.y) * snap.scale, snap))
        obs = snap.obs
        v, phi = ACTION_TABLE[obs.action]
        lines = [
            f"**{rid}** {obs.mode}, model v{obs.model_version}"
            if obs.model_version
            else f"**{rid}** {obs.mode}, no model",
            f"action {obs.action} (v {v:+d}, phi {phi:+d}), state {obs.state}, seq {obs.seq}",
        ]
        if snap.q is not None:
            self._log(f"{rid}/q", rr.BarChart(np.asarray(snap.q)))
            lines.append("Q: " + ", ".join(f"{a}: {q:.3g}" for a, q in enumerate(snap.q)))
        self._log(f"{rid}/step", rr.TextDocument("\n\n".join(lines), media_type="text/markdown"))
        for name, mu in snap.mu.items():
            if mu is not None:
                self._log(f"{rid}/mu/{name}", rr.Scalars(np.asarray(mu)))
        self.shown["snapshot"] += 1

    def _blob(self, kind: str, y: np.ndarray, snap: Snapshot) -> Any:
        """Return the archetype drawing one object's features (in JPEG pixels)."""
        rr = self._rr
        color = BLOB_COLORS[kind]
        radius = rr.Radius.ui_points(_MARKER_UI_POINTS)
        if kind == "ball":
            return rr.Points2D([y], radii=radius, colors=[color], labels=["ball"])
        if kind == "goal":  # corners ul, bl, ur, br: outline ul-bl-br-ur-ul
            ul, bl, ur, br = y.reshape(4, 2)
            return rr.LineStrips2D([[ul, bl, br, ur, ul]], radii=radius, colors=[color])
        if kind == "line":
            return rr.LineStrips2D([y.reshape(2, 2)], radii=radius, colors=[color])
        x_c, width, height = y
        return rr.Boxes2D(
            centers=[[x_c, snap.height_px / 2.0]],
            sizes=[[width, height]],
            colors=[color],
            labels=["robot"],
        )

    def telemetry(self, tel: Telemetry) -> None:
        """Show a robot's telemetry as series, and its health when it changes."""
        rr, rid = self._rr, tel.robot
        self._now(rid)
        for name in TELEMETRY_SERIES:
            self._log(f"{rid}/telemetry/{name}", rr.Scalars(float(getattr(tel, name))))
        health = (tel.mode, tel.camera_ok, tel.link_ok, tel.stop_reason, tel.model_version)
        if self._health.get(rid) != health:
            self._health[rid] = health
            text = (
                f"mode {tel.mode}, model v{tel.model_version}, camera "
                f"{'ok' if tel.camera_ok else 'STALLED'}, link {'ok' if tel.link_ok else 'FAULT'}"
            )
            if tel.stop_reason:
                text += f": {tel.stop_reason}"
            level = "INFO" if tel.camera_ok and tel.link_ok else "WARN"
            self._log(f"{rid}/health", rr.TextLog(text, level=level))
        self.shown["telemetry"] += 1

    def referee(self, event: RefereeEvent) -> None:
        """Show a referee event and its reward in the robot's event log."""
        self._now(event.robot)
        text = f"{event.event}, reward {event.reward:+g}" + (", reset" if event.reset else "")
        self._log(f"{event.robot}/events", self._rr.TextLog(text, level="INFO"))
        self.shown["referee"] += 1
