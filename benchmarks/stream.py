"""Benchmark of live streaming: 30 Hz RGB-D from the edge agent to the backend over Zenoh on loopback.

    python -m benchmarks.stream [--seconds 30] [--sim-dir DIR]

A synthetic capture is rendered first (not timed) and replayed in real time through the agent
twice, each time in a fresh child process: once recording only (the baseline), once recording
and streaming to a `ZenohLiveSource` in this process (peer to peer over tcp/127.0.0.1, the
backend listening). Reported: sustained throughput at the backend (messages, megabytes and
colour frames per second), latency from each message's log time on the agent to its arrival
at the backend (p50 / p99, colour images and IMU), completeness (received against recorded),
and the CPU cost on both ends: the agent's CPU per captured second with and without streaming,
and the backend process's CPU per captured second while receiving. Ground-truth instance images
are not recorded (what a real robot sends).
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks.machine import describe_machine
from shared.sim.pipeline import SimConfig, run_sim
from shared.zenoh_session import ZenohConfig

ROBOT = "bench"


def free_tcp_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def run_agent_child(sim_dir: Path, out: Path, connect: list[str] | None) -> dict:
    """The agent in this (fresh) process: real-time replay, optionally streaming to `connect`."""
    from edge_agent.config import AgentConfig
    from edge_agent.run import run_agent

    config = AgentConfig()
    config.robot = ROBOT
    config.sim.replay = sim_dir
    config.sim.realtime = True
    config.sim.preload_images = True
    config.sim.record_ground_truth = False
    config.recorder.output_dir = out
    config.health.console = False
    if connect:
        config.stream.enabled = True
        config.stream.zenoh = ZenohConfig(mode="peer", connect=connect, multicast_scouting=False)
        config.stream.backfill.linger_s = 2.0
    summary = run_agent(config)
    return {"cpu_s": summary.cpu_seconds, "wall_s": summary.wall_seconds,
            "messages": sum(summary.messages_per_topic.values()), "capture": str(summary.capture_dir)}


def main() -> None:
    from backend.ingest.live_source import LiveSourceConfig, ZenohLiveSource
    from shared.topics import COLOR_IMAGE, IMU

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--sim-dir", type=Path, default=None, help="reuse a `rag3dsg sim` run instead of rendering one")
    options = parser.parse_args()
    print(f"machine: {describe_machine()}")
    context = multiprocessing.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp:
        sim_dir = options.sim_dir
        if sim_dir is None:
            sim_dir = Path(tmp) / "sim"
            print(f"rendering {options.seconds:g} s of the synthetic office (not timed) ...", flush=True)
            run_sim(SimConfig(scene="office", seed=7, seconds=options.seconds, out=sim_dir))

        print("baseline: the agent recording only ...", flush=True)
        with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
            baseline = pool.submit(run_agent_child, sim_dir, Path(tmp) / "baseline", None).result()

        port = free_tcp_port()
        config = LiveSourceConfig(robot=ROBOT, zenoh=ZenohConfig(mode="peer", listen=[f"tcp/127.0.0.1:{port}"],
                                                                  multicast_scouting=False))
        source = ZenohLiveSource(config).start()
        arrivals: list[tuple[str, int, int, int]] = []  # topic, log time, arrival, bytes

        def consume() -> None:
            for message in source:
                arrivals.append((message.topic, message.log_time_ns, time.time_ns(), len(message.data)))

        consumer = threading.Thread(target=consume, daemon=True)
        cpu0 = time.process_time()
        consumer.start()
        print("streaming: the agent recording and streaming to this process ...", flush=True)
        with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
            streamed = pool.submit(run_agent_child, sim_dir, Path(tmp) / "streamed", [f"tcp/127.0.0.1:{port}"]).result()
        consumer.join(120)
        backend_cpu = time.process_time() - cpu0
        stats = source.snapshot()
        source.close()

    captured_s = streamed["wall_s"]
    span_s = (arrivals[-1][2] - arrivals[0][2]) * 1e-9 if len(arrivals) > 1 else float("nan")
    colour = [(arr - log) / 1e6 for topic, log, arr, _ in arrivals if topic == COLOR_IMAGE.name]
    imu = [(arr - log) / 1e6 for topic, log, arr, _ in arrivals if topic == IMU.name]
    total_bytes = sum(n for *_, n in arrivals)
    print(f"received {len(arrivals)} of {streamed['messages']} recorded messages "
          f"({stats.received_live} live, {stats.received_backfill} backfilled, lost {len(stats.lost)} ranges)")
    print(f"throughput: {len(arrivals) / span_s:.0f} messages/s, {total_bytes / span_s / 1e6:.1f} MB/s, "
          f"{len(colour) / span_s:.1f} colour frames/s over {span_s:.1f} s")
    for name, values in (("colour image", colour), ("IMU", imu)):
        if values:
            print(f"latency log time -> backend, {name}: p50 {np.percentile(values, 50):.1f} ms, "
                  f"p99 {np.percentile(values, 99):.1f} ms")
    print(f"agent CPU per captured second: {baseline['cpu_s'] / baseline['wall_s']:.3f} recording only, "
          f"{streamed['cpu_s'] / captured_s:.3f} recording and streaming")
    print(f"backend CPU per captured second while receiving: {backend_cpu / captured_s:.3f}")


if __name__ == "__main__":
    main()
