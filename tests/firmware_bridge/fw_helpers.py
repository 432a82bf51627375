"""Real pty parts for the firmware bridge tests: a raw host, a cuttable cable, a CRC reference."""

import os
import select
import threading
import time
import tty

import serial

from cvarl.firmware_bridge.protocol import FrameDecoder, Hello, HelloReply, encode_frame

PERIOD_S = 1 / 30  # the default control period


def reference_crc16(data: bytes) -> int:
    """CRC-16/IBM-3740 bit by bit, as an MCU author would write it from PROTOCOL.md."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def trailer(crc: int) -> bytes:
    return bytes((0x80 | (crc & 0x7F), 0x80 | ((crc >> 7) & 0x7F), 0x80 | (crc >> 14)))


class RawHost:
    """A host that writes frames with pyserial and nothing else: no heartbeat, no retries."""

    def __init__(self, path: str) -> None:
        self.port = serial.Serial(path, 115200, timeout=0.02, exclusive=True)
        self.decoder = FrameDecoder()
        self.seq = 0
        self.history = []  # every frame received, matched or not

    def send(self, message) -> int:
        self.seq += 1
        self.port.write(encode_frame(message, self.seq))
        return self.seq

    def write(self, data: bytes) -> None:
        self.port.write(data)

    def receive(self, predicate, timeout_s: float = 2.0):
        """Return the first frame from the MCU satisfying ``predicate``, or None."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            frames = self.decoder.feed(self.port.read(4096))
            self.history += frames  # all of them: a later one in the batch may be looked for
            found = next((frame for frame in frames if predicate(frame)), None)
            if found is not None:
                return found
        return None

    def find(self, predicate):
        """Return the first frame received so far satisfying ``predicate``, or None."""
        return next((frame for frame in self.history if predicate(frame)), None)

    def hello(self, nonce: int = 0xC0FFEE) -> HelloReply:
        self.send(Hello(nonce))
        reply = self.receive(lambda f: isinstance(f.message, HelloReply))
        assert reply is not None and reply.message.nonce == nonce
        return reply.message

    def close(self) -> None:
        self.port.close()


class Cable:
    """A pty at ``path`` bridged by a thread to the emulator's pty; each direction can fail.

    ``cut_tx`` drops host-to-MCU bytes (a broken TX wire); ``inject_rx`` adds bytes on the
    MCU-to-host line (noise).
    """

    def __init__(self, far_path: str, path: str) -> None:
        self.far = os.open(far_path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.far)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.symlink(os.ttyname(self.slave), path)
        self.path = path
        self.tx_cut = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            ready, _, _ = select.select([self.master, self.far], [], [], 0.05)
            if self.master in ready:
                data = os.read(self.master, 4096)
                if not self.tx_cut.is_set():
                    os.write(self.far, data)
            if self.far in ready:
                os.write(self.master, os.read(self.far, 4096))

    def inject_rx(self, data: bytes) -> None:
        os.write(self.master, data)

    def close(self) -> None:
        self._stop = True
        self._thread.join()
        for fd in (self.far, self.master, self.slave):
            os.close(fd)


def wait_until(predicate, timeout_s: float = 3.0, poll_s: float = 0.005) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()
