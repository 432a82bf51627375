"""Valid wire messages for tests: every field of an ObsAction or Telemetry set, any changed."""

from __future__ import annotations

from typing import Any

from cvarl.shared.messages import ObjectFeatures, ObsAction, Telemetry


def obs_action(seq: int = 41, **changes: Any) -> ObsAction:
    """An ObsAction of robot r1, boot b0, with a visible ball and an unseen goal."""
    values: dict[str, Any] = dict(
        robot="r1",
        boot="b0",
        seq=seq,
        t_s=12.5,
        action=1,
        u=(1.0, 1.0),
        mode="greedy",
        model_version=3,
        state=17,
        objects={
            "ball": ObjectFeatures(kind="ball", y=(320.5, 240.0)),
            "goal": ObjectFeatures(kind="goal", y=None),
        },
    )
    return ObsAction(**(values | changes))


def telemetry(**changes: Any) -> Telemetry:
    """A Telemetry of robot r1, boot b0, 10 frames in, its link down."""
    values: dict[str, Any] = dict(
        robot="r1",
        boot="b0",
        t_s=1.0,
        frames=10,
        loop_hz=30.0,
        loop_ms_median=1.2,
        loop_ms_p99=3.0,
        missed_deadlines=0,
        model_version=0,
        mode="explore",
        camera_ok=True,
        link_ok=False,
        stop_reason="link fault",
        spool_records=5,
        spool_dropped_segments=0,
        rejected_messages=1,
    )
    return Telemetry(**(values | changes))
