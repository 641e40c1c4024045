"""The real CH110 driver (pyserial, reader thread, reconnects) against real pseudo-terminals.

`PtyDevice` is a test double for the CH110's USB-serial adapter: a pseudo-terminal pair in raw
mode, reached through a symlink as a udev rule provides it. The test writes a simulated IMU's
frames into the master side at 200 Hz; the driver reads the slave through the symlink.
"Unplugging" closes the pair (the driver's reads fail with EIO, as on a vanished USB tty) and
points the symlink at a fresh pair.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import tty
from pathlib import Path

import numpy as np
import pytest

from edge_agent.sensors.base import ImuSample
from edge_agent.sensors.ch110 import HI91_FRAME_SIZE, encode_frame
from edge_agent.sensors.ch110_serial import Ch110Config, Ch110Imu
from shared.sim.imu import CH110_G_MPS2, from_ch110_units
from tests.ch110_util import as_float32, packets_from_record, simulated_record

RATE_HZ = 200.0


class PtyDevice:
    """A pseudo-terminal pair standing in for the CH110 on USB serial (see the module docstring)."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = self.slave = -1
        self.plug_in()

    def plug_in(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)  # no byte translated (no CR/LF mapping, no echo, no signals)
        staging = self.link.with_name(self.link.name + ".new")
        os.symlink(os.ttyname(self.slave), staging)
        os.replace(staging, self.link)  # atomic, like udev updating its symlink

    def unplug(self) -> None:
        os.close(self.master)
        os.close(self.slave)
        self.master = self.slave = -1

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self.master, view):]

    def close(self) -> None:
        if self.master >= 0:
            self.unplug()


class Collector:
    def __init__(self) -> None:
        self.samples: list[ImuSample] = []
        self._lock = threading.Lock()

    def __call__(self, sample) -> None:
        with self._lock:
            self.samples.append(sample)

    def count(self) -> int:
        with self._lock:
            return len(self.samples)


def wait_until(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.005)


def write_paced(device: PtyDevice, frames: list[bytes], rate_hz: float) -> None:
    start = time.monotonic()
    for i, frame in enumerate(frames):
        delay = start + i / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        device.write(frame)


@pytest.fixture
def link(tmp_path):
    return tmp_path / "ch110"


def fast_config(link: Path, **overrides) -> Ch110Config:
    values = dict(port=str(link), baud=460800, read_timeout_s=0.02, reconnect_interval_s=0.05,
                  expected_rate_hz=RATE_HZ, rate_window_s=0.5, g_mps2=CH110_G_MPS2)
    values.update(overrides)
    return Ch110Config(**values)


def started_driver(link: Path) -> tuple[PtyDevice, Collector, Ch110Imu]:
    """A pseudo-terminal device on `link` and a driver reading it into a Collector, connected."""
    device = PtyDevice(link)
    collector = Collector()
    driver = Ch110Imu(fast_config(link))
    driver.start(collector)
    try:
        wait_until(lambda: driver.stats.connected, 2.0, "the driver to open the port")
    except BaseException:
        driver.stop()
        raise
    return device, collector, driver


def test_stream_with_corruption_and_unplug_arrives_in_order_in_si_units(link):
    count, unplug_at = 480, 240
    record = simulated_record(count, seed=21, rate_hz=RATE_HZ)
    # Shift the device clock so its uint32 ms counter wraps mid-stream (frame 120).
    shift = 2**32 - int(record.timestamp_ms[120])
    record.timestamp_ms = ((record.timestamp_ms.astype(np.int64) + shift) % 2**32).astype(np.uint32)
    packets = packets_from_record(record)
    frames = [encode_frame(p) for p in packets]
    corrupted = set(range(17, count, 41))
    for i in corrupted:
        damaged = bytearray(frames[i])
        damaged[HI91_FRAME_SIZE - 20] ^= 0x01  # one bit of the quaternion: the CRC must catch it
        frames[i] = bytes(damaged)
    intact = [i for i in range(count) if i not in corrupted]

    device, collector, driver = started_driver(link)
    try:
        write_paced(device, frames[:unplug_at], RATE_HZ)
        first_half = sum(1 for i in intact if i < unplug_at)
        wait_until(lambda: collector.count() == first_half, 2.0, "the frames written before the unplug")

        device.unplug()
        wait_until(lambda: not driver.stats.connected, 2.0, "the driver to notice the unplug")
        time.sleep(0.15)  # unplugged for a while: the driver retries a missing device
        device.plug_in()
        wait_until(lambda: driver.stats.reconnects == 1 and driver.stats.connected, 2.0, "the reconnect")
        write_paced(device, frames[unplug_at:], RATE_HZ)
        wait_until(lambda: collector.count() == len(intact), 2.0, "the frames written after the replug")
        time.sleep(0.05)  # nothing extra may trickle in
        measured_rate = driver.measured_rate_hz
    finally:
        t0 = time.monotonic()
        driver.stop()
        stop_s = time.monotonic() - t0
        device.close()

    assert stop_s < 0.5
    samples = collector.samples
    assert len(samples) == len(intact)
    expected = from_ch110_units(record)
    # The unwrapped device clock: ms * 1e6 plus one full 2^32 ms once the counter has wrapped.
    expected_ns = expected.device_stamp_ns[intact] + np.where(np.array(intact) >= 120, 2**32 * 1_000_000, 0)
    np.testing.assert_array_equal([s.device_stamp_ns for s in samples], expected_ns)
    wire = [as_float32(packets[i]) for i in intact]
    np.testing.assert_array_equal([s.linear_acceleration for s in samples], np.array([p.acc_g for p in wire]) * CH110_G_MPS2)
    np.testing.assert_array_equal([s.angular_velocity for s in samples], np.radians([p.gyr_dps for p in wire]))
    np.testing.assert_allclose([s.linear_acceleration for s in samples], expected.accel[intact], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose([s.angular_velocity for s in samples], expected.gyro[intact], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose([s.orientation_xyzw for s in samples], expected.orientation_xyzw[intact], atol=1e-6)
    assert all(s.stamp_ns is None for s in samples)
    host = np.array([s.host_receive_ns for s in samples])
    assert np.all(np.diff(host) >= 0) and abs(host[-1] - time.time_ns()) < 5e9

    parser = driver.parser_stats()
    assert parser.crc_errors == len(corrupted) and parser.length_errors == 0
    assert parser.packets == driver.stats.samples == len(intact)
    assert driver.stats.errors == len(corrupted)
    assert driver.stats.reconnects == 1 and driver.disconnects == 1 and driver.open_failures >= 1
    assert driver.unwrapper.wraps == 1 and driver.unwrapper.resets == 0
    assert 150.0 < measured_rate < 250.0


def test_waits_for_a_device_that_is_not_there_yet(link):
    collector = Collector()
    driver = Ch110Imu(fast_config(link))
    device = None
    try:
        driver.start(collector)
        wait_until(lambda: driver.open_failures >= 2, 2.0, "failed opens of the missing port")
        assert not driver.stats.connected and str(link) in driver.stats.last_error
        device = PtyDevice(link)
        wait_until(lambda: driver.stats.connected, 2.0, "the port to appear")
        packets = packets_from_record(simulated_record(5))
        device.write(b"".join(encode_frame(p) for p in packets))
        wait_until(lambda: collector.count() == 5, 2.0, "five samples")
        assert driver.stats.reconnects == 0  # the first connection is not a reconnect
    finally:
        driver.stop()
        if device is not None:
            device.close()
    assert [s.device_stamp_ns for s in collector.samples] == [p.system_time_ms * 1_000_000 for p in packets]


def test_a_silent_port_is_reopened_and_a_raising_callback_does_not_stop_the_reader(link):
    device = PtyDevice(link)
    calls = []

    def flaky(sample):
        calls.append(sample)
        if len(calls) == 1:
            raise RuntimeError("consumer bug")

    driver = Ch110Imu(fast_config(link, stale_timeout_s=0.2))
    try:
        driver.start(flaky)
        wait_until(lambda: driver.stats.connected, 2.0, "the driver to open the port")
        wait_until(lambda: driver.disconnects >= 1 and driver.stats.connected, 2.0, "a reopen after silence")
        assert "no data" in driver.stats.last_error
        frames = [encode_frame(p) for p in packets_from_record(simulated_record(3))]
        device.write(b"".join(frames))
        wait_until(lambda: len(calls) == 3, 2.0, "three callbacks")
    finally:
        driver.stop()
        device.close()
    assert driver.callback_errors == 1 and driver.stats.samples == 2 and driver.stats.errors == 1


def test_a_rate_far_below_the_expected_one_is_logged(link, caplog):
    device = PtyDevice(link)
    driver = Ch110Imu(fast_config(link, rate_window_s=0.25))
    frames = [encode_frame(p) for p in packets_from_record(simulated_record(40))]
    try:
        with caplog.at_level(logging.WARNING, logger="edge_agent.sensors.ch110_serial"):
            driver.start(lambda sample: None)
            wait_until(lambda: driver.stats.connected, 2.0, "the driver to open the port")
            write_paced(device, frames, 50.0)  # a quarter of the configured 200 Hz
            wait_until(lambda: driver.stats.samples == len(frames), 2.0, "all samples")
    finally:
        driver.stop()
        device.close()
    assert 30.0 < driver.measured_rate_hz < 70.0
    assert any("packets/s measured" in r.getMessage() for r in caplog.records)


def test_a_baud_too_slow_for_the_rate_is_logged_at_start(link, caplog):
    driver = Ch110Imu(fast_config(link, baud=115200))
    with caplog.at_level(logging.WARNING, logger="edge_agent.sensors.ch110_serial"):
        driver.start(lambda sample: None)
        driver.stop()
    assert any("115200 baud carries at most 140" in r.getMessage() for r in caplog.records)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="baud"):
        Ch110Config(baud=0)
    with pytest.raises(ValueError, match="port"):
        Ch110Config(port=" ")
    with pytest.raises(ValueError, match="reconnect_interval_s"):
        Ch110Config(reconnect_interval_s=-1.0)
    with pytest.raises(ValueError, match="rate_warning_fraction"):
        Ch110Config(rate_warning_fraction=1.5)


def test_a_crc_valid_frame_with_a_zero_quaternion_or_a_nan_is_dropped_and_counted_and_the_stream_goes_on(link):
    """Issue 14 (4): one such frame stopped `edge-agent run` when its sample reached the message
    builder. Now the sample is dropped at the edge, counted by reason, and every sample delivered
    encodes as a sensor_msgs/Imu."""
    from dataclasses import replace

    from shared import messages

    packets = [as_float32(p) for p in packets_from_record(simulated_record(6))]
    bad = [replace(packets[1], quat_wxyz=(0.0, 0.0, 0.0, 0.0)), replace(packets[3], acc_g=(float("nan"), 0.0, 1.0))]
    stream = [packets[0], bad[0], packets[2], bad[1], packets[4], packets[5]]
    device, collector, driver = started_driver(link)
    try:
        device.write(b"".join(encode_frame(p) for p in stream))
        wait_until(lambda: collector.count() == 4, 2.0, "the four good samples")
        time.sleep(0.1)
    finally:
        driver.stop()
        device.close()
    assert collector.count() == 4
    assert dict(driver.invalid_samples) == {"orientation not a unit quaternion": 1, "non-finite acc_g": 1}
    assert driver.stats.errors == 2 and "dropped a sample" in driver.stats.last_error
    for sample in collector.samples:
        assert abs(np.linalg.norm(sample.orientation_xyzw) - 1.0) < 1e-12
        messages.encode(messages.imu(sample.host_receive_ns, "imu", sample.linear_acceleration,
                                     sample.angular_velocity, sample.orientation_xyzw))
