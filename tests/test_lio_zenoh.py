"""FAST-LIO2 odometry over a real Zenoh session on loopback, as zenoh-bridge-ros2dds carries it."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from edge_agent.sensors.base import OdometrySample
from edge_agent.sensors.lio import LioConfig, ZenohLioOdometry, odometry_cdr
from shared.frames import Extrinsics
from shared.sim.lio import SimulatedLioConfig as SimLioConfig
from shared.sim.lio import simulate_lio
from shared.sim.trajectory import Trajectory
from shared.zenoh_session import open_session
from tests.zenoh_util import connecting, free_tcp_port, listening, wait_until


@pytest.fixture
def lio_pair():
    """A LIO source listening on a free port and a 'bridge' session publishing to it."""
    port = free_tcp_port()
    source = ZenohLioOdometry(LioConfig(key="Odometry", zenoh=listening(port)))
    received: list[OdometrySample] = []
    lock = threading.Lock()

    def collect(sample):
        with lock:
            received.append(sample)

    source.start(collect)
    bridge = open_session(connecting(port))
    publisher = bridge.declare_publisher("Odometry")
    # Wait until the subscriber is known to the publisher's session, so no message is lost at start.
    assert wait_until(lambda: publisher.matching_status.matching)
    yield source, publisher, received
    publisher.undeclare()
    bridge.close()
    source.stop()


def test_odometry_arrives_with_its_lidar_clock_stamp_and_pose(lio_pair):
    source, publisher, received = lio_pair
    trajectory = Trajectory.circle(3.0, radius_m=1.0, speed_mps=0.5)
    stream = simulate_lio(trajectory, Extrinsics(), SimLioConfig(), 3.0, np.random.default_rng(1))
    sent = []
    for i in range(len(stream.t_true_ns)):
        sample = OdometrySample(
            device_stamp_ns=int(stream.device_stamp_ns[i]), host_receive_ns=0, stamp_ns=None, pose=stream.poses[i],
            linear_velocity=stream.linear_velocity[i], angular_velocity=stream.angular_velocity[i],
        )
        sent.append(sample)
        publisher.put(odometry_cdr(sample))
    assert wait_until(lambda: len(received) == len(sent))
    for got, want in zip(received, sent):
        assert got.device_stamp_ns == want.device_stamp_ns
        assert got.stamp_ns is None and got.host_receive_ns > 0
        dt, dr = got.pose.distance_to(want.pose)
        assert dt < 1e-12 and dr < 1e-9
        np.testing.assert_allclose(got.linear_velocity, want.linear_velocity, atol=1e-12)
        assert (got.frame_id, got.child_frame_id) == ("camera_init", "body")
    assert source.stats.samples == len(sent) and source.stats.errors == 0


def test_a_garbled_message_is_counted_and_the_stream_goes_on(lio_pair):
    source, publisher, received = lio_pair
    good = OdometrySample(device_stamp_ns=5, host_receive_ns=0, stamp_ns=None, pose=Trajectory.stationary(1.0).pose(0.0))
    publisher.put(b"\x00\x01 not cdr")
    publisher.put(odometry_cdr(good))
    assert wait_until(lambda: len(received) == 1 and source.stats.errors == 1)
    assert received[0].device_stamp_ns == 5
    assert "undecodable" in source.stats.last_error
