"""The HiPNUC CH110 on a USB serial port: a SensorSource that survives unplugging.

A reader thread opens the port with pyserial, hands whatever each read returns to a
`Ch110Parser` and calls the callback once per 0x91 packet with an `ImuSample` in SI units.
When the device goes away (SerialException or OSError, EIO from a vanished tty, a port that
stays silent past `stale_timeout_s`) the thread closes the port, counts the loss and reopens
the same path every `reconnect_interval_s` until the device is back; it ends only on stop().
Open the port through a stable name (the /dev/ch110 udev symlink of deploy/jetson/ch110.md),
so a re-enumerated adapter (ttyUSB0 -> ttyUSB1) is still found.
"""

from __future__ import annotations

import logging
import math
import os
from collections import Counter
import threading
from dataclasses import dataclass, replace
from typing import Optional

import serial

from edge_agent.sensors.base import DeviceUnavailable, SampleCallback, SensorSource
from edge_agent.sensors.ch110 import (
    MAX_PAYLOAD_SIZE, WIRE_G_MPS2, Ch110Parser, Ch110ParserStats, MsCounterUnwrapper, max_frame_rate_hz,
    packet_problem,
    to_imu_sample,
)
from shared.timeutil import monotonic_ns, wall_clock_ns
from shared.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass
class Ch110Config:
    """Where the CH110 is and how the driver treats it."""

    port: str = "/dev/ch110"
    """Serial device path: the udev symlink (recommended), /dev/serial/by-id/..., or /dev/ttyUSB0."""
    baud: int = 460800
    """Host-side baud rate; must equal the device's (set it on the CH110 as in deploy/jetson/ch110.md)."""
    read_timeout_s: float = 0.05
    """Longest a single read blocks waiting for bytes, seconds; bounds how fast stop() takes effect."""
    reconnect_interval_s: float = 0.5
    """Wait between attempts to reopen the port after losing it, seconds."""
    stale_timeout_s: float = 2.0
    """An open port that delivers no byte for this long is treated as lost and reopened, seconds."""
    expected_rate_hz: float = 200.0
    """The output rate the device is configured for, Hz (the rate check compares against it)."""
    rate_warning_fraction: float = 0.8
    """Warn when the measured packet rate falls below this fraction of expected_rate_hz."""
    rate_window_s: float = 2.0
    """Window over which the packet rate is measured, seconds."""
    g_mps2: float = WIRE_G_MPS2
    """m/s^2 per g of the acceleration on the wire (HiPNUC's SDK: 9.8)."""
    max_payload_size: int = MAX_PAYLOAD_SIZE
    """Largest payload length the parser accepts before calling a header false, bytes."""
    exclusive: bool = True
    """Lock the port (flock) so no second process reads bytes meant for the agent."""
    require_device_at_start: bool = True
    """`edge-agent run` fails (one line, no capture) when the port is not there at the start; False
    starts anyway and waits for the device in the background."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if not isinstance(self.port, str) or not self.port.strip():
            raise ConfigError(f"{owner}.port must be a device path, got {self.port!r}")
        if isinstance(self.baud, bool) or not isinstance(self.baud, int) or self.baud <= 0:
            raise ConfigError(f"{owner}.baud must be a positive integer, got {self.baud!r}")
        for name in ("read_timeout_s", "reconnect_interval_s", "stale_timeout_s", "expected_rate_hz",
                     "rate_window_s", "g_mps2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{owner}.{name} must be a positive number, got {value!r}")
        if not 0.0 < self.rate_warning_fraction <= 1.0:
            raise ConfigError(f"{owner}.rate_warning_fraction must be in (0, 1], got {self.rate_warning_fraction!r}")
        if not 1 <= self.max_payload_size <= 0xFFFF:
            raise ConfigError(f"{owner}.max_payload_size must be in [1, 65535], got {self.max_payload_size!r}")


class Ch110Imu(SensorSource):
    """The real CH110 driver: one ImuSample per 0x91 packet, through unplug and replug."""

    name = "ch110"

    def __init__(self, config: Ch110Config | None = None) -> None:
        super().__init__()
        self.config = config or Ch110Config()
        self.parser = Ch110Parser(self.config.max_payload_size)
        self.unwrapper = MsCounterUnwrapper()
        self.disconnects = 0
        """Times an open port was lost (error, EIO, or silence past stale_timeout_s)."""
        self.open_failures = 0
        """Attempts to open the port that failed (device absent, busy, no permission)."""
        self.measured_rate_hz = 0.0
        """Packets per second over the last full rate window (0 until one has passed)."""
        self.callback_errors = 0
        self.invalid_samples: Counter = Counter()
        """CRC-valid packets dropped because they cannot be IMU samples, by reason (packet_problem)."""
        self._lock = threading.Lock()
        self._thread: Optional[threading.Thread] = None
        self._port: Optional[serial.Serial] = None
        self._ever_connected = False
        self._rate_low = False
        self._window_start_ns = 0
        self._window_packets = 0
        self._connected_since_ns = 0
        self._last_byte_ns = 0
        self._losses_without_data = 0

    # --- SensorSource -------------------------------------------------------------------------

    def require_present(self) -> None:
        """DeviceUnavailable when the port does not exist or cannot be opened for reading and writing."""
        if not self.config.require_device_at_start:
            return
        port = self.config.port
        if not os.path.exists(port):
            raise DeviceUnavailable(f"CH110 IMU: serial port {port} does not exist; check the USB cable and the udev "
                                    "rule (deploy/jetson/ch110.md), set --ch110.port, or record without it: --imu none")
        if not os.access(port, os.R_OK | os.W_OK):
            raise DeviceUnavailable(f"CH110 IMU: no permission to open {port}; add the user to the dialout group "
                                    "(deploy/jetson/ch110.md)")

    def start(self, callback: SampleCallback) -> None:
        if self._thread is not None:
            raise RuntimeError("Ch110Imu already started")
        capacity = max_frame_rate_hz(self.config.baud)
        if self.config.expected_rate_hz > capacity:
            log.warning("CH110: %d baud carries at most %.0f frames/s of 82 bytes, below the expected %.0f Hz; "
                        "raise the device's baud rate (deploy/jetson/ch110.md)", self.config.baud, capacity,
                        self.config.expected_rate_hz)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(callback,), name="ch110-reader", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join()
            self._thread = None
        self._close()

    # --- health -------------------------------------------------------------------------------

    def parser_stats(self) -> Ch110ParserStats:
        """A snapshot of the parser's counters."""
        with self._lock:
            return replace(self.parser.stats)

    # --- reader thread ------------------------------------------------------------------------

    def _run(self, callback: SampleCallback) -> None:
        while not self._stop.is_set():
            try:
                if self._port is None and not self._open():
                    self._stop.wait(self.config.reconnect_interval_s)
                    continue
                self._read_once(callback)
            except Exception as exc:  # the reader must outlive anything the device or OS does
                self._lost(f"{type(exc).__name__}: {exc}")

    def _open(self) -> bool:
        try:
            port = serial.Serial(port=self.config.port, baudrate=self.config.baud,
                                 timeout=self.config.read_timeout_s, exclusive=self.config.exclusive)
        except (serial.SerialException, OSError, ValueError) as exc:
            with self._lock:
                self.open_failures += 1
                self.stats.last_error = f"cannot open {self.config.port}: {exc}"
            if self.open_failures == 1 or self.open_failures % 20 == 0:
                log.warning("CH110: %s (failure %d; retrying every %g s)", self.stats.last_error,
                            self.open_failures, self.config.reconnect_interval_s)
            return False
        now = monotonic_ns()
        with self._lock:
            self._port = port
            # Bytes of a frame cut off by the unplug will never be completed.
            self.parser.reset()
            if self._ever_connected:
                self.stats.reconnects += 1
            self._ever_connected = True
            self.stats.connected = True
            self._connected_since_ns = now
            self._last_byte_ns = now
            self._window_start_ns = now
            self._window_packets = 0
        log.info("CH110: reading %s at %d baud", self.config.port, self.config.baud)
        return True

    def _read_once(self, callback: SampleCallback) -> None:
        port = self._port
        assert port is not None
        data = port.read(max(1, port.in_waiting))
        now = monotonic_ns()
        if not data:
            if now - self._last_byte_ns > self.config.stale_timeout_s * 1e9:
                self._lost(f"no data from {self.config.port} for {self.config.stale_timeout_s:g} s")
            self._update_rate(now)
            return
        received = wall_clock_ns()
        self._last_byte_ns = now
        self._losses_without_data = 0
        with self._lock:
            before = self.parser.stats.crc_errors + self.parser.stats.length_errors
            packets = self.parser.feed(data)
            self.stats.errors += self.parser.stats.crc_errors + self.parser.stats.length_errors - before
        for packet in packets:
            problem = packet_problem(packet)
            if problem is not None:  # drop this sample only; the capture goes on
                self.invalid_samples[problem] += 1
                self.stats.errors += 1
                self.stats.last_error = f"dropped a sample: {problem}"
                dropped = sum(self.invalid_samples.values())
                if dropped in (1, 1000) or dropped % 10000 == 0:
                    log.warning("CH110: dropped a sample (%s); %s so far", problem, dict(self.invalid_samples))
                continue
            sample = to_imu_sample(packet, received, self.unwrapper, self.config.g_mps2)
            try:
                callback(sample)
            except Exception as exc:  # a consumer bug must not stop the capture
                self.callback_errors += 1
                self.stats.errors += 1
                self.stats.last_error = f"callback failed: {type(exc).__name__}: {exc}"
                if self.callback_errors == 1 or self.callback_errors % 1000 == 0:
                    log.exception("CH110: callback raised (%d time(s) so far)", self.callback_errors)
                continue
            self.stats.samples += 1
        self._window_packets += len(packets)
        self._update_rate(now)

    def _update_rate(self, now_ns: int) -> None:
        elapsed = now_ns - self._window_start_ns
        if elapsed < self.config.rate_window_s * 1e9:
            return
        self.measured_rate_hz = self._window_packets * 1e9 / elapsed
        self._window_start_ns, self._window_packets = now_ns, 0
        low = self.measured_rate_hz < self.config.rate_warning_fraction * self.config.expected_rate_hz
        if low and not self._rate_low:
            capacity = max_frame_rate_hz(self.config.baud)
            log.warning("CH110: %.1f packets/s measured, %.0f Hz expected (at %d baud the link carries at most "
                        "%.0f/s); check the device's output rate and baud (deploy/jetson/ch110.md)",
                        self.measured_rate_hz, self.config.expected_rate_hz, self.config.baud, capacity)
        elif not low and self._rate_low:
            log.info("CH110: packet rate back to %.1f/s", self.measured_rate_hz)
        self._rate_low = low

    def _lost(self, reason: str) -> None:
        with self._lock:
            self.stats.last_error = reason
            self.stats.connected = False
            self.disconnects += 1
        self._losses_without_data += 1
        # A device that stays silent would otherwise log every stale_timeout_s.
        if self._losses_without_data == 1 or self._losses_without_data % 30 == 0:
            log.warning("CH110: lost %s (%s; %d time(s) in a row without data); reopening every %g s",
                        self.config.port, reason, self._losses_without_data, self.config.reconnect_interval_s)
        self._close()
        self.measured_rate_hz = 0.0
        self._stop.wait(self.config.reconnect_interval_s)

    def _close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # closing a vanished device can fail; it is gone either way
                pass
        self.stats.connected = False

    @property
    def connected_for_s(self) -> float:
        """Seconds since the port was last opened (0 while not connected)."""
        return (monotonic_ns() - self._connected_since_ns) / 1e9 if self.stats.connected else 0.0
