"""The whole edge agent on the synthetic world: the same pipeline as on the robot, end to end."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from edge_agent.cli import main as edge_agent
from edge_agent.run import run_agent
from shared import messages
from shared.sim.clocks import ClockConfig
from shared.sim.lio import SimulatedLioConfig as SimLioConfig
from shared.sim.pipeline import SimConfig, run_sim
from shared.sim.recording import SimRecording
from tests.sim_util import replay_agent_config

REPO = Path(__file__).resolve().parents[1]


def read_capture(capture_dir: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([capture_dir]) as reader:
        for connection, _, raw in reader.messages():
            out.setdefault(connection.topic, []).append(messages.decode(raw, connection.msgtype))
    return out


@pytest.fixture(scope="module")
def exact_sim(tmp_path_factory) -> Path:
    """A short synthetic run whose LIO has no drift or noise and whose clocks are synchronised,
    so the recorded camera poses can be held to the issue's 5 mm / 0.2 degree bound."""
    out = tmp_path_factory.mktemp("edge") / "sim"
    exact_lio = SimLioConfig(
        translation_drift_m_per_sqrt_m=0.0, yaw_drift_rad_per_sqrt_m=0.0, yaw_drift_rad_per_sqrt_rad=0.0,
        position_noise_m=0.0, rotation_noise_rad=0.0, velocity_noise_mps=0.0, angular_velocity_noise_radps=0.0,
        clock=ClockConfig.synchronised(latency_s=0.03),
    )
    run_sim(SimConfig(scene="office", seed=2, seconds=3.0, out=out, lio=exact_lio))
    return out


def test_a_simulated_capture_has_every_stream_and_exact_poses(exact_sim, tmp_path):
    config = replay_agent_config(exact_sim, tmp_path)
    config.lio_time_base = "host"  # the exact run's LiDAR clock is the host's (PTP on)
    summary = run_agent(config)
    recording = SimRecording(exact_sim)
    frames = list(recording.frames())
    capture = read_capture(summary.capture_dir)
    assert len(capture["/camera/color/image_raw/compressed"]) == len(frames)
    assert len(capture["/camera/aligned_depth_to_color/image_raw"]) == len(frames)
    assert len(capture["/camera/color/camera_info"]) == len(frames)
    assert len(capture["/imu/data"]) == len(recording.imu()[0])
    assert len(capture["/lio/odometry"]) == len(recording.lio()[0])
    assert len(capture["/camera/pose_status"]) == len(frames)
    assert len(capture["/sim/instance"]) == len(frames)  # the synthetic world's ground truth travels along
    assert (summary.capture_dir / "world.json").read_bytes() == (exact_sim / "world.json").read_bytes()
    assert capture["/agent/health"] and capture["/tf_static"]
    assert summary.dropped == {"color": 0, "depth": 0, "imu": 0, "odometry": 0}

    # Every colour frame after the first odometry state is posed, within 5 mm and 0.2 degrees of the truth.
    truth = recording.camera_poses()
    color_stamps = sorted(messages.stamp_ns(m) for m in capture["/camera/color/image_raw/compressed"])
    base = color_stamps[0] - frames[0].color_stamp_ns
    poses = {messages.stamp_ns(m): messages.pose_from_msg(m) for m in capture["/camera/pose"]}
    first_lio = recording.lio()[0][0, 0]  # true time of the first odometry state
    errors = []
    for frame in frames:
        stamp = base + frame.color_stamp_ns
        if frame.t_true_ns > first_lio:
            assert stamp in poses, f"frame {frame.index} has no pose"
        if stamp in poses:
            errors.append(poses[stamp].distance_to(truth[frame.index]))
    errors = np.array(errors)
    assert len(errors) >= 0.85 * len(frames)
    assert errors[:, 0].max() < 0.005 and np.degrees(errors[:, 1].max()) < 0.2


def test_depth_and_colour_survive_the_recording(exact_sim, tmp_path):
    config = replay_agent_config(exact_sim, tmp_path)
    summary = run_agent(config)
    capture = read_capture(summary.capture_dir)
    frame = next(iter(SimRecording(exact_sim).frames()))
    depth = messages.depth_from_image(capture["/camera/aligned_depth_to_color/image_raw"][0])
    np.testing.assert_array_equal(depth, frame.load_depth_mm())  # lossless
    import cv2

    jpeg = cv2.imdecode(np.frombuffer(bytes(capture["/camera/color/image_raw/compressed"][0].data), np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(cv2.cvtColor(jpeg, cv2.COLOR_BGR2RGB).astype(int) - frame.load_color()).mean() < 4  # JPEG q90
    info = messages.intrinsics_from_camera_info(capture["/camera/color/camera_info"][0])
    assert (info.width, info.height, info.fx) == (640, 480, 615.0)


def _agent(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "edge_agent.cli", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for_messages(capture_dir: Path, min_bytes: int = 2_000_000, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        files = list(capture_dir.glob("*.mcap"))
        if files and files[0].stat().st_size > min_bytes:
            return
        time.sleep(0.1)
    raise AssertionError(f"the agent wrote nothing to {capture_dir} in {timeout_s} s")


@pytest.mark.slow
def test_sigterm_finishes_the_capture_cleanly(exact_sim, tmp_path):
    process = _agent(["run", "--sim.replay", str(exact_sim), "--sim.realtime", "--out", str(tmp_path),
                      "--recorder.capture-name", "cap", "--health.no-console"])
    _wait_for_messages(tmp_path / "cap")
    process.send_signal(signal.SIGTERM)
    output, _ = process.communicate(timeout=30)
    assert process.returncode == 0, output
    assert "SIGTERM received" in output
    capture = read_capture(tmp_path / "cap")  # rosbags opens it: metadata and footer were written
    assert 0 < len(capture["/camera/color/image_raw/compressed"]) < len(list(SimRecording(exact_sim).frames()))


@pytest.mark.slow
def test_sigkill_then_recover_keeps_the_capture(exact_sim, tmp_path):
    process = _agent(["run", "--sim.replay", str(exact_sim), "--sim.realtime", "--out", str(tmp_path),
                      "--recorder.capture-name", "cap", "--recorder.chunk-size-bytes", "1000000", "--health.no-console"])
    chunk = 1_000_000
    # 12 chunks: about 0.4 s of capture, so the kept IMU count clears the bound below with margin
    # (at 8 chunks a loaded machine left 49 IMU messages against > 50).
    _wait_for_messages(tmp_path / "cap", min_bytes=12 * chunk)
    os.kill(process.pid, signal.SIGKILL)
    process.communicate(timeout=30)
    crashed = tmp_path / "cap" / "cap_0.mcap"
    crashed_size = crashed.stat().st_size
    assert edge_agent(["recover", str(tmp_path / "cap")]) == 0
    assert crashed.stat().st_size == crashed_size  # the original is never touched
    assert [p.name for p in (tmp_path / "cap").glob("*.recovered.mcap")] == ["cap_0.recovered.mcap"]
    # All but at most the chunk being filled survives: the recovered message bytes cover the
    # crashed file up to its last chunk (chunks hold ~1 MB of messages plus small record overhead).
    kept = 0
    with AnyReader([tmp_path / "cap"]) as reader:
        for _, _, raw in reader.messages():
            kept += len(raw)
    assert kept >= crashed_size - 2 * chunk
    capture = read_capture(tmp_path / "cap")
    assert len(capture["/camera/color/image_raw/compressed"]) > 5 and len(capture["/imu/data"]) > 50


def test_info_reports_a_capture(exact_sim, tmp_path, capsys):
    config = replay_agent_config(exact_sim, tmp_path)
    summary = run_agent(config)
    assert edge_agent(["info", str(summary.capture_dir)]) == 0
    out = capsys.readouterr().out
    assert "/imu/data" in out and "pose coverage" in out
    assert edge_agent(["info", str(tmp_path / "missing")]) == 2


def _pose_record(capture_dir: Path) -> tuple[list[str], list[tuple[float, ...]]]:
    """Each frame's pose method (from /camera/pose_status) and each recorded pose, stamps relative to the first."""
    capture = read_capture(capture_dir)
    statuses = [m.status[0].message for m in capture["/camera/pose_status"]]
    stamps = [messages.stamp_ns(m) for m in capture["/camera/pose"]]
    poses = [(s - stamps[0], *messages.pose_from_msg(m).translation) for s, m in zip(stamps, capture["/camera/pose"])]
    return statuses, poses


@pytest.mark.slow  # two full replays, about 15 s
def test_a_replay_gives_the_same_poses_however_far_the_worker_lags(tmp_path, monkeypatch):
    """Odometry that arrives after the frame's max_wait_s (0.6 s LIO latency against 0.5 s) makes
    the decision depend on when the worker looks. A replay must not depend on the machine's load:
    a worker that drains its queues in large batches records the same capture as a prompt one."""
    from edge_agent.pipeline import EdgePipeline

    sim = tmp_path / "sim"
    late_lio = SimLioConfig(clock=ClockConfig.synchronised(latency_s=0.6))
    run_sim(SimConfig(scene="office", seed=3, seconds=4.0, out=sim, lio=late_lio))

    def capture(name: str):
        config = replay_agent_config(sim, tmp_path, name)
        config.lio_time_base = "host"
        return run_agent(config)

    prompt = capture("prompt")
    drain = EdgePipeline._process_queues

    def lagging(self):  # a loaded machine: the worker comes back to its queues late
        time.sleep(0.15)
        drain(self)

    monkeypatch.setattr(EdgePipeline, "_process_queues", lagging)
    lagged = capture("lagged")
    assert prompt.poses["imu_propagated"] > 0, prompt.poses  # the late odometry does matter here
    assert lagged.poses == prompt.poses
    assert _pose_record(lagged.capture_dir) == _pose_record(prompt.capture_dir)


def test_images_paused_for_low_disk_are_counted_in_the_summary(exact_sim, tmp_path):
    """Issue 14 (8): while images were paused for low disk the summary said "dropped: color 0"."""
    from edge_agent.run import describe_summary

    config = replay_agent_config(exact_sim, tmp_path)
    config.lio_time_base = "host"
    config.recorder.min_free_disk_bytes = config.recorder.resume_free_disk_bytes = 2**62  # never enough
    summary = run_agent(config)
    capture = read_capture(summary.capture_dir)
    frames = len(list(SimRecording(exact_sim).frames()))
    color = "/camera/color/image_raw/compressed"
    assert summary.skipped_low_disk.get(color, 0) + len(capture.get(color, [])) == frames
    assert summary.skipped_low_disk[color] > 0 and capture["/imu/data"]  # IMU goes on
    assert f"not recorded while the disk was low: " in describe_summary(summary)
