"""Benchmark of teleoperation latency: a key typed into `rag3dsg teleop` to the base's command, on loopback.

    python -m benchmarks.teleop_latency [--presses 50] [--base recording|can]

`rag3dsg teleop` runs as a child process on a pseudo-terminal, as an operator would run it, and
talks over Zenoh (tcp/127.0.0.1, peer to peer) to the robot's command gate in this process
(edge_agent/teleop/). Each press: with the robot at rest, 'w' is written into the pty's master
and timed until the gate's first non-zero command reaches the base; then a space, timed until
the first zero. Between presses the robot rests for a random 0.2-0.4 s.

The base: `recording` (default), a recording double defined here that only notes when the
gate calls `send_motion`; `can`, the SCOUT MINI driver (edge_agent/sensors/scout_mini.py) on
python-can's virtual bus with the simulated base (shared/sim/scout_base.py) answering, timed to
the 0x111 frame seen by a third node on that bus: key press to CAN frame.
"""

from __future__ import annotations

import argparse
import fcntl
import os
import random
import socket
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import describe_machine
from edge_agent.teleop.zenoh_commands import RobotTeleop, TeleopConfig
from shared.zenoh_session import ZenohConfig, open_session

ROBOT = "bench"
REPO = Path(__file__).resolve().parents[1]


class CommandLog:
    """(monotonic time, linear, angular) of every command that reached the base, and a way to wait for one."""

    def __init__(self) -> None:
        self.entries: list[tuple[float, float, float]] = []
        self.changed = threading.Condition()

    def add(self, linear: float, angular: float) -> None:
        with self.changed:
            self.entries.append((time.monotonic(), linear, angular))
            self.changed.notify_all()

    def first_after(self, t0: float, predicate, timeout_s: float = 3.0) -> float | None:
        """When the first command at or after `t0` satisfying `predicate(linear, angular)` came; None after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while True:
                first = None
                for at, linear, angular in reversed(self.entries):  # newest first, back to t0
                    if at < t0:
                        break
                    if predicate(linear, angular):
                        first = at
                if first is not None:
                    return first
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.changed.wait(left)


class RecordingBase:
    """A recording double of the base (it moves nothing): notes each send_motion; link up, no error."""

    link_up, error_code = True, 0

    def __init__(self, log: CommandLog) -> None:
        self.log = log

    def send_motion(self, linear_mps: float, angular_rps: float) -> None:
        self.log.add(linear_mps, angular_rps)

    def status(self):
        return self


class CanBase:
    """The SCOUT MINI driver on a virtual bus with the simulated base; a listener logs every 0x111."""

    def __init__(self, log: CommandLog) -> None:
        import can

        from edge_agent.sensors.scout_mini import ScoutBaseConfig, ScoutMini
        from shared.scout_mini import protocol
        from shared.sim.scout_base import SimulatedScoutBase

        channel = f"teleop-bench-{os.getpid()}"
        self.sim = SimulatedScoutBase(channel).start()
        self.driver = ScoutMini(ScoutBaseConfig(enabled=True, interface="virtual", channel=channel))
        self.driver.start(lambda sample: None)
        self.listener = can.Bus(interface="virtual", channel=channel)
        self._stop = threading.Event()

        def listen() -> None:
            while not self._stop.is_set():
                message = self.listener.recv(0.1)
                if message is None:
                    continue
                frame = protocol.decode(message.arbitration_id, bytes(message.data))
                if isinstance(frame, protocol.MotionCommand):
                    log.add(frame.linear_mps, frame.angular_rps)

        self._thread = threading.Thread(target=listen, daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 10.0
        while not self.driver.status().link_up:
            if time.monotonic() > deadline:
                raise RuntimeError("the driver never heard the simulated base")
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.driver.stop()
        self.sim.stop()
        self.listener.shutdown()


def free_tcp_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def run(presses: int, base_kind: str) -> dict:
    log = CommandLog()
    can_base = CanBase(log) if base_kind == "can" else None
    base = can_base.driver if can_base is not None else RecordingBase(log)
    port = free_tcp_port()
    session = open_session(ZenohConfig(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False))
    teleop = RobotTeleop(TeleopConfig(enabled=True), ROBOT, base, session=session)
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 200, 0, 0))
    child = subprocess.Popen(
        [sys.executable, "-m", "backend.cli", "teleop", "--robot", ROBOT, "--operator", "bench",
         "--zenoh.connect", f"tcp/127.0.0.1:{port}", "--zenoh.no-multicast-scouting"],
        stdin=slave, stdout=slave, stderr=slave, cwd=REPO, start_new_session=True)
    drain = threading.Thread(target=lambda: _drain(master), daemon=True)
    drain.start()
    go, stop = [], []
    try:
        deadline = time.monotonic() + 30.0
        while teleop.gate.state().holder is None or termios.tcgetattr(slave)[3] & termios.ICANON:
            if time.monotonic() > deadline or child.poll() is not None:
                raise RuntimeError("rag3dsg teleop did not claim the robot")
            time.sleep(0.05)
        for i in range(presses):
            time.sleep(random.uniform(0.2, 0.4))
            t0 = time.monotonic()
            os.write(master, b"w")
            moved = log.first_after(t0, lambda linear, _: linear > 0)
            t1 = time.monotonic()
            os.write(master, b" ")
            stopped = log.first_after(t1, lambda linear, angular: linear == 0 and angular == 0)
            if moved is None or stopped is None:
                raise RuntimeError(f"press {i}: the base got no {'motion' if moved is None else 'stop'}")
            go.append(moved - t0)
            stop.append(stopped - t1)
        os.write(master, b"q")
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
        teleop.close()
        session.close()
        if can_base is not None:
            can_base.close()
        os.close(slave)
        os.close(master)
    return {"go": np.array(go) * 1000, "stop": np.array(stop) * 1000}


def _drain(fd: int) -> None:
    while True:
        try:
            if not os.read(fd, 4096):
                return
        except OSError:
            return


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presses", type=int, default=50)
    parser.add_argument("--base", choices=("recording", "can"), default="recording")
    args = parser.parse_args()
    result = run(args.presses, args.base)
    target = "the 0x111 frame on the virtual CAN bus" if args.base == "can" else "the gate's send_motion call"
    print(f"machine: {describe_machine()}")
    print(f"{args.presses} presses, key written into the pty -> {target}:")
    for name, label in (("go", "'w' -> first non-zero command"), ("stop", "space -> first zero command")):
        values = result[name]
        print(f"  {label}: median {np.median(values):.1f} ms, p95 {np.percentile(values, 95):.1f} ms, "
              f"min {values.min():.1f} ms, max {values.max():.1f} ms")


if __name__ == "__main__":
    main()
