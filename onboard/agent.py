"""The onboard control loop: camera -> blobs -> state pipeline -> action -> DRIVE -> records.

One step per frame (:meth:`Agent.step`):

1. take the next frame (waiting at most ``camera.stall_timeout_ms``);
2. extract each object's features (:class:`~cvarl.onboard.blobs.BlobExtractor`);
3. pick the action: greedy on the active model's Q-table
   (:class:`~cvarl.shared.policy.Policy`, the same code as in training); with no model,
   explore (random actions held for random durations, the paper's data collection, timed
   on the frames' clock so a simulation explores alike at any speed) or stop, as
   ``agent.no_model`` says;
4. send it to the motors (``drive(v, phi)``; the firmware bridge's ``MotorLink`` returns at
   once);
5. push (u(t), y(t)) into the policy's history, and hand the ObsAction to the stream (a
   queue put: spooling and Zenoh happen on the stream's threads), with the reward and
   event of any referee events received since the last step (the outcome of the last
   action, seen in this frame); at ``agent.telemetry_hz`` also a Telemetry. A referee
   event that resets the world (a trial's end) restarts the policy's history; the next
   ObsAction says so (``restart``), as the first one after the failsafe does. Every
   ``agent.status_interval_s`` (30 s) one status line goes to the log: loop rate, mode,
   camera, link, spool backlog, ack lag (how long the oldest record not yet heard of has
   waited for an ack) and the active model.

Failsafe: no frame within the stall timeout, or a link fault, commands STOP, sets the mode
to ``failsafe`` and puts the reason in telemetry (``stop_reason``, which ``cvarl fleet
status`` shows as a warning) and the log, one line per cause (the link's reason says what
is wrong: no reply from the MCU, an MCU of another protocol version, the port held by
another process; the camera's, its last error: it would not open, or gave no frame). A
camera that is not there at start is opened by the loop, and tried again every second
(:data:`~cvarl.onboard.camera.REOPEN_S`), so the robot joins the fleet, stopped, and
says why, as it does for a link that is not there. The robot resumes when frames and the
link are back (and logs so); the policy's history restarts (warming up) after a gap.
Frames the link dropped from the MCU (by reason) and the MCU's reports of frames it
dropped (RX_ERRORS, which stops nothing) are logged at the telemetry rate when they grew.

A model swap (push or rollback, done on the stream's model thread) replaces the manager's
``policy`` reference; the loop sees it at its next frame and replays its last few (action,
features) pairs into the new policy, so the new model acts from that frame on without
another warm-up.

Example:
    cvarl onboard --config deploy/robots/r1.toml
"""

from __future__ import annotations

import logging
import secrets
import time
from collections import deque
from collections.abc import Callable
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from cvarl.firmware_bridge.stats import LinkStats
from cvarl.onboard.blobs import BlobExtractor
from cvarl.onboard.camera import REOPEN_S, Camera, CameraError, FrameGrabber, StallDetector
from cvarl.onboard.config import OnboardConfig
from cvarl.onboard.models import ModelManager
from cvarl.onboard.snapshot import Snapshotter
from cvarl.onboard.stream import Stream
from cvarl.shared.actions import ACTION_TABLE, STOP_ACTION
from cvarl.shared.explore import Explorer
from cvarl.shared.messages import ENDING_EVENTS, ObjectFeatures, ObsAction, Telemetry, encode
from cvarl.shared.policy import Insight, Policy

__all__ = ["Agent", "Motors"]

logger = logging.getLogger(__name__)

_HISTORY = 32
_TIMING_WINDOW = 512


class Motors(Protocol):
    """What the loop needs of the motor link (``cvarl.firmware_bridge.link.MotorLink``)."""

    def drive(self, v: int, phi: int) -> int:
        """Command (v, phi) for one step; returns at once."""
        ...

    def stop(self) -> int:
        """Command STOP now; returns at once."""
        ...

    @property
    def fault(self) -> str | None:
        """What is wrong with the link, or None."""
        ...

    def stats(self) -> LinkStats:
        """The link's counters (frames dropped by reason among them)."""
        ...


class _Timing:
    """Step times of the last steps, for telemetry."""

    def __init__(self, period_s: float) -> None:
        self.period_ms = period_s * 1000.0
        self._ms = np.zeros(_TIMING_WINDOW)
        self._n = 0
        self.missed = 0

    def add(self, ms: float) -> None:
        self._ms[self._n % _TIMING_WINDOW] = ms
        self._n += 1
        if ms > self.period_ms:
            self.missed += 1

    def summary(self) -> tuple[float, float]:
        window = self._ms[: min(self._n, _TIMING_WINDOW)]
        if not len(window):
            return 0.0, 0.0
        return float(np.median(window)), float(np.percentile(window, 99))


class Agent:
    """The robot's control loop.

    Args:
        config: The robot's config.
        camera: The camera; opened by the loop if it is not (again every second while it
            will not open: the failsafe holds the robot stopped and says why).
        motors: The motor link (opened).
        models: The model manager (its ``policy`` is the active model).
        stream: The Zenoh stream (started), or ``None`` to run without a network.
        threaded_camera: Read the camera on a thread of its own (real devices); a frame
            source that steps a simulation is read in lockstep instead.
        boot: This run's boot id; a random hex id by default.
        clock: Monotonic clock in seconds.
    """

    def __init__(
        self,
        config: OnboardConfig,
        *,
        camera: Camera,
        motors: Motors,
        models: ModelManager,
        stream: Stream | None,
        threaded_camera: bool = True,
        boot: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.robot = config.robot
        self.camera = camera
        self.motors = motors
        self.models = models
        self.stream = stream
        self.boot = boot or secrets.token_hex(8)
        self._clock = clock
        cam = config.camera
        self.extractor = BlobExtractor(config.blobs, width_px=cam.width_px, height_px=cam.height_px)
        self._kinds = {name: c.kind for name, c in config.blobs.colors().items()}
        self._grabber = FrameGrabber(camera).start() if threaded_camera else None
        self._stall_s = cam.stall_timeout_ms / 1000.0
        rng = np.random.default_rng(config.agent.seed)
        a = config.agent
        self._explorer = Explorer(
            rng, a.explore_hold_min_s, a.explore_hold_max_s, len(ACTION_TABLE)
        )
        self._policy: Policy | None = None
        self._history: deque[tuple[int, dict[str, NDArray[np.float64]]]] = deque(maxlen=_HISTORY)
        self._timing = _Timing(1.0 / cam.fps)
        self._telemetry_period_s = 1.0 / a.telemetry_hz
        self._next_telemetry_s = 0.0
        self._stall = StallDetector(cam.stall_timeout_ms)
        self._stall.start(clock())
        self._frames_in_period = 0
        self._period_start_s = clock()
        self._status_period_s = a.status_interval_s
        self._status_at = (clock(), 0)  # time and frame count of the last status line
        self.seq = 0
        self.frames = 0
        self.mode = "stop"
        self.stop_reason: str | None = None
        self.camera_ok = True
        self.link_ok = True
        self.last_obs: ObsAction | None = None
        #: The history was cleared since the last ObsAction (its ``restart`` flag).
        self._restart = False
        #: What the failsafe logged last (``None`` while driving): one line per cause.
        self._failsafe_cause: str | None = None
        self._camera_error: str | None = None  # the lockstep camera's last error
        self._link_drops = (0, 0)  # spans the link dropped, MCU reports of RX_ERRORS
        self.snapshots = (
            Snapshotter(config.snapshot, stream.publish_snapshot)
            if stream is not None and config.snapshot.hz > 0
            else None
        )

    def __repr__(self) -> str:
        return f"Agent({self.robot!r}, boot={self.boot})"

    @property
    def missed_deadlines(self) -> int:
        """Steps since start that took longer than one frame period."""
        return self._timing.missed

    def close(self) -> None:
        """Stop the camera and snapshot threads and command STOP."""
        if self._grabber is not None:
            self._grabber.stop()
        if self.snapshots is not None:
            self.snapshots.close()
        self._stop_motors()

    def _stop_motors(self) -> None:
        try:
            self.motors.stop()
        except OSError as err:
            logger.warning("%s: STOP not sent: %s", self, err)

    def _next_frame(self) -> tuple[NDArray[np.uint8], float] | None:
        if self._grabber is not None:
            return self._grabber.next(self._stall_s)
        try:
            got = self.camera.open().read()
        except CameraError as err:
            self._camera_error = str(err)
            if not self.camera.is_open:
                time.sleep(REOPEN_S)  # before it is tried again
            return None
        self._camera_error = None
        return got

    @property
    def camera_error(self) -> str | None:
        """The camera's last error (it would not open, or gave no frame); None after a frame."""
        return self._grabber.error if self._grabber is not None else self._camera_error

    def _failsafe(self, reason: str, now_s: float, *, cause: str | None = None) -> None:
        """Command STOP and restart the policy; log once per cause (``reason`` by default)."""
        cause = cause or reason
        if self._failsafe_cause != cause:
            logger.warning("%s: failsafe STOP: %s", self, reason)
            self._failsafe_cause = cause
        self.stop_reason = reason
        self.mode = "failsafe"
        self._stop_motors()
        if self._policy is not None:
            self._policy.reset()
        self._history.clear()
        self._restart = True
        self._maybe_telemetry(now_s)

    def step(self) -> ObsAction | None:
        """Run one control step; return the ObsAction, or None when the failsafe held."""
        got = self._next_frame()
        now_s = self._clock()
        if got is None:
            self.camera_ok = not self._stall.stalled(now_s)
            if not self.camera_ok:
                gap_ms = self._stall.gap_s(now_s) * 1000
                error = self.camera_error
                why = f" ({error})" if error else ""
                reason = f"camera: no frame for {gap_ms:.0f} ms{why}"
                self._failsafe(reason, now_s, cause=f"camera{why}")
            return None
        frame, t_s = got
        start_s = self._clock()
        self._stall.frame(start_s)
        self.camera_ok = True
        fault = self.motors.fault
        self.link_ok = fault is None
        if fault is not None:
            self._failsafe(f"link: {fault}", start_s)
            return None
        ys = self.extractor.extract(frame)
        policy = self._active_policy()
        state = None
        if policy is not None:
            action = policy.act(ys)
            state = policy.last_state
            mode = "greedy"
        elif self.config.agent.no_model == "explore":
            action, mode = self._explorer.act(float(t_s)), "explore"
        else:
            action, mode = STOP_ACTION, "stop"
        v, phi = ACTION_TABLE[action]
        try:
            self.motors.drive(v, phi)
        except OSError as err:
            self._failsafe(f"link: {err}", start_s)
            return None
        self._timing.add((self._clock() - start_s) * 1000.0)
        snapshot = self.snapshots is not None and self.snapshots.due(start_s)
        insight: Insight | None = None
        if snapshot and policy is not None:
            insight = policy.insight()  # before push: the values the action was chosen on
        reward, event, reset = self._referee()
        if reset:
            self._history.clear()
            if policy is not None:
                policy.reset()
        else:
            if policy is not None:
                policy.push(action, ys)
            self._history.append((action, ys))
        if self._failsafe_cause is not None:
            logger.info("%s: failsafe over, driving again (it was: %s)", self, self.stop_reason)
            self._failsafe_cause = None
        self.mode, self.stop_reason = mode, None
        obs = ObsAction(
            robot=self.robot,
            boot=self.boot,
            seq=self.seq,
            t_s=float(t_s),
            action=action,
            u=(float(v), float(phi)),
            mode=mode,
            model_version=0 if policy is None else policy.version,
            state=state,
            objects={n: ObjectFeatures.from_array(self._kinds[n], y) for n, y in ys.items()},
            reward=reward,
            event=event,
            restart=self._restart and self.seq > 0,
        )
        self._restart = reset  # the next record is the first on the cleared history
        if self.stream is not None:
            self.stream.submit_obs(self.boot, self.seq, encode(obs))
        if snapshot and self.snapshots is not None:
            self.snapshots.offer(start_s, frame, obs, insight)
        self.seq += 1
        self.frames += 1
        self._frames_in_period += 1
        self.last_obs = obs
        self._maybe_telemetry(self._clock())
        return obs

    def _referee(self) -> tuple[float | None, str | None, bool]:
        """Return the summed reward, the step's event and whether the world was reset.

        An ObsAction carries one event: of several in one step, the last that ends an
        episode (a ``pass`` followed by a ``collision`` must still end it), else the last.
        """
        if self.stream is None:
            return None, None, False
        events = self.stream.take_events()
        if not events:
            return None, None, False
        reward = sum(e.reward for e in events)
        ending = [e for e in events if e.event in ENDING_EVENTS]
        event = (ending or events)[-1].event
        return reward, event, any(e.reset for e in events)

    def _active_policy(self) -> Policy | None:
        policy = self.models.policy
        if policy is not self._policy:
            if policy is not None:
                policy.reset()
                for action, ys in self._history:
                    policy.push(action, ys)
                logger.info("%s: now acting on model v%d", self, policy.version)
            self._policy = policy
        return policy

    def telemetry(self, now_s: float) -> Telemetry:
        """Return the current Telemetry."""
        median_ms, p99_ms = self._timing.summary()
        elapsed_s = max(now_s - self._period_start_s, 1e-9)
        stats = self.stream.spool_stats if self.stream is not None else None
        rejected = self.models.rejected + (self.stream.rejected if self.stream else 0)
        return Telemetry(
            robot=self.robot,
            boot=self.boot,
            t_s=now_s,
            frames=self.frames,
            loop_hz=self._frames_in_period / elapsed_s,
            loop_ms_median=median_ms,
            loop_ms_p99=p99_ms,
            missed_deadlines=self._timing.missed,
            model_version=self.models.active_version,
            mode=self.mode,
            camera_ok=self.camera_ok,
            link_ok=self.link_ok,
            stop_reason=self.stop_reason,
            spool_records=stats.records if stats else 0,
            spool_dropped_segments=stats.dropped_segments if stats else 0,
            rejected_messages=rejected,
            spool_first_seq=self.stream.spool_first_seq if self.stream is not None else None,
        )

    def _maybe_status(self, now_s: float) -> None:
        at_s, frames = self._status_at
        if now_s - at_s < self._status_period_s:
            return
        self._status_at = (now_s, self.frames)
        stream = self.stream
        logger.info(
            "%s: status: loop %.1f Hz, mode %s, camera %s, link %s, spool %s records, "
            "ack lag %s, model %s",
            self,
            (self.frames - frames) / (now_s - at_s),
            self.mode,
            "ok" if self.camera_ok else "stalled",
            "ok" if self.link_ok else "faulted",
            stream.spool_stats.records if stream is not None else "no",
            f"{stream.ack_wait_s(time.monotonic()):.1f} s" if stream is not None else "-",
            f"v{self.models.active_version}" if self.models.active_version else "none",
        )

    def _maybe_telemetry(self, now_s: float) -> None:
        self._maybe_status(now_s)
        if now_s < self._next_telemetry_s:
            return
        self._next_telemetry_s = now_s + self._telemetry_period_s
        self._log_link_drops()
        if self.stream is not None:
            self.stream.submit_telemetry(encode(self.telemetry(now_s)))
        self._frames_in_period = 0
        self._period_start_s = now_s

    def _log_link_drops(self) -> None:
        stats = self.motors.stats()
        drops = (stats.resyncs, stats.mcu_rx_errors)
        if drops == self._link_drops:
            return
        logger.warning(
            "%s: link dropped %d frames from the MCU since the last report (%d since start: "
            "%s); the MCU reported dropping frames from the host %d times since start",
            self,
            stats.resyncs - self._link_drops[0],
            stats.resyncs,
            stats.drops_text(),
            stats.mcu_rx_errors,
        )
        self._link_drops = drops

    def run(self, *, max_frames: int = 0, should_stop: Callable[[], bool] = lambda: False) -> int:
        """Run steps until ``should_stop()`` or ``max_frames`` ObsActions (0: no limit).

        Returns:
            The number of ObsActions produced.
        """
        start = self.frames
        try:
            while not should_stop() and (max_frames == 0 or self.frames - start < max_frames):
                self.step()
        finally:
            self._stop_motors()
        return self.frames - start
