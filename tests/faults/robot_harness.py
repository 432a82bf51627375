"""A robot's real parts in this process, for robot-side fault injection.

:class:`RobotUnderTest` is the onboard :class:`~cvarl.onboard.agent.Agent` with its real
:class:`~cvarl.firmware_bridge.link.MotorLink` on a pty to the MCU
:class:`~cvarl.firmware_bridge.emulator.Emulator`, and a camera whose frames come from
:class:`PacedFrames` (at the control rate, on the agent's frame-grabber thread, as a device
would). Each part can fail on demand: the emulator can be unplugged and replugged or stalled
and resumed, the frames can stall, and the control loop can freeze (commands stop while the
link's own thread still sends heartbeats). The emulator records when the motors stopped and
when each DRIVE arrived, which is what the fault tests measure.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from cvarl.firmware_bridge.emulator import Emulator, EmulatorConfig
from cvarl.firmware_bridge.link import LinkConfig, MotorLink
from cvarl.firmware_bridge.protocol import STATE_DRIVING
from cvarl.onboard.agent import Agent
from cvarl.onboard.camera import SourceCamera
from cvarl.onboard.config import AgentConfig, CameraConfig, ModelsConfig, OnboardConfig
from cvarl.onboard.models import ModelManager, ModelStore

FPS = 30.0
PERIOD_MS = 1000.0 / FPS
#: The promise: motors stopped within the deadman (250 ms) plus one control period.
STOP_BOUND_MS = 250.0 + PERIOD_MS


class PacedFrames:
    """Frames at ``fps`` on the monotonic clock; :meth:`stall` holds them back.

    Args:
        fps: Frame rate.
        width_px: Frame width.
        height_px: Frame height.
    """

    def __init__(self, fps: float = FPS, width_px: int = 64, height_px: int = 48) -> None:
        self._period_s = 1.0 / fps
        self._next_s = time.monotonic()
        self._flowing = threading.Event()
        self._flowing.set()
        self._closed = False
        self._frame = np.zeros((height_px, width_px, 3), np.uint8)
        self._frame[:] = (40, 140, 40)

    def stall(self) -> None:
        """Hold frames back (a camera that hangs inside its read)."""
        self._flowing.clear()

    def resume(self) -> None:
        """Give frames again."""
        self._next_s = time.monotonic()
        self._flowing.set()

    def close(self) -> None:
        """Release a read held by a stall."""
        self._closed = True
        self._flowing.set()

    def read(self) -> tuple[np.ndarray, float]:
        """Return the next frame when it is due (blocks while stalled)."""
        while not self._flowing.wait(0.05):
            pass
        if self._closed:
            raise OSError("frames closed")
        now = time.monotonic()
        if self._next_s > now:
            time.sleep(self._next_s - now)
        self._next_s = max(self._next_s + self._period_s, time.monotonic() - self._period_s)
        return self._frame.copy(), time.monotonic()


class RobotUnderTest:
    """The agent, its motor link and the MCU emulator, running on threads of this process.

    Args:
        folder: The test's folder (pty link, models).
        public_key: The trainer's public key (no model is pushed; the agent explores).
        stall_timeout_ms: The camera stall timeout of the agent.
        mcu_config: The emulated MCU's settings (another protocol version, say).
        mcu_silent: Start the MCU stalled: it answers nothing until ``mcu.resume()``.
    """

    def __init__(
        self,
        folder: Path,
        public_key,
        *,
        stall_timeout_ms: float = 200.0,
        mcu_config: EmulatorConfig | None = None,
        mcu_silent: bool = False,
    ) -> None:
        self.tty = str(folder / "ttyMCU")
        self.mcu = Emulator(mcu_config, link_path=self.tty)
        self.mcu.start()
        if mcu_silent:
            self.mcu.stall()
        self.link = MotorLink(LinkConfig(port=self.tty, control_hz=FPS))
        self.link.open()
        camera_cfg = CameraConfig(
            source="code", width_px=64, height_px=48, fps=FPS, stall_timeout_ms=stall_timeout_ms
        )
        self.config = OnboardConfig(
            robot="r1",
            camera=camera_cfg,
            models=ModelsConfig(dir=str(folder / "models")),
            agent=AgentConfig(seed=1, telemetry_hz=10),
        )
        store = ModelStore(self.config.models.dir, robot="r1", public_key=public_key).open()
        self.frames = PacedFrames(FPS, camera_cfg.width_px, camera_cfg.height_px)
        self.camera = SourceCamera(self.frames, camera_cfg).open()
        self.agent = Agent(
            self.config,
            camera=self.camera,
            motors=self.link,
            models=ModelManager(store, rng=np.random.default_rng(0)),
            stream=None,
            threaded_camera=True,
        )
        self.errors: list[BaseException] = []
        self._running = threading.Event()
        self._running.set()
        self._stop = False
        self._thread = threading.Thread(target=self._loop, name="agent loop", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        try:
            while not self._stop:
                self._running.wait()
                if not self._stop:
                    self.agent.step()
        except BaseException as err:  # the test asserts none happened
            self.errors.append(err)

    @property
    def alive(self) -> bool:
        """The control loop runs and raised nothing."""
        return self._thread.is_alive() and not self.errors

    def freeze(self) -> None:
        """Stop the control loop between two steps (commands stop; heartbeats go on)."""
        self._running.clear()

    def thaw(self) -> None:
        """Let the control loop run again."""
        self._running.set()

    def driving_since(self, t_s: float, timeout_s: float, steps: int = 3) -> float | None:
        """Wait until the agent drives again after ``t_s``: ``steps`` DRIVEs applied.

        Returns:
            When the first DRIVE after ``t_s`` arrived at the MCU, or None on timeout.
        """
        end_s = time.monotonic() + timeout_s
        while time.monotonic() < end_s:
            drives = self.mcu.drives_after(t_s)
            driving = self.mcu.command().state == STATE_DRIVING
            if len(drives) >= steps and driving and self.agent.mode != "failsafe":
                return drives[0]
            time.sleep(0.005)
        return None

    def stop_after(self, t_s: float, timeout_s: float = 2.0):
        """Wait for the first time the motors stopped after ``t_s``; the MotorStop or None."""
        end_s = time.monotonic() + timeout_s
        while time.monotonic() < end_s:
            stop = next((s for s in self.mcu.motor_stops() if s.at_s >= t_s), None)
            if stop is not None:
                return stop
            time.sleep(0.005)
        return None

    def close(self) -> None:
        """Stop the loop, the agent, the link and the emulator (also after a failure)."""
        self._stop = True
        self._running.set()
        self.frames.close()
        self._thread.join(timeout=5.0)
        self.agent.close()
        self.camera.close()
        self.link.close()
        self.mcu.stop()
