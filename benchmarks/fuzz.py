"""Fuzzing the inputs the project cannot choose (issue 14): mutated inputs against each parser's promise.

    python -m benchmarks.fuzz [--cases N] [--seed S] [--target ch110|cdr|mcap|answer|all]
    python -m benchmarks.fuzz --target cdr --seed S --case K     # replay one case, with its traceback

Not a test (tests/test_fuzz_benchmark.py runs a few hundred cases per target to keep it working).
Each case takes a valid input, applies one to four mutations drawn from a generator seeded with
(seed, target, case) - bit flips, byte insertion and deletion, truncation, splices with another
input, random garbage, repeated slices, length fields set to extremes, and mutations that keep a
checksum valid so the damage reaches past it - and feeds the result to the real code:

- ch110: a simulated CH110's 0x91 frames, written into a real pseudo-terminal (as
  tests/test_ch110_serial.py does) that the real driver (`Ch110Imu`: pyserial, its reader thread,
  `Ch110Parser`) reads, delivering into the real `EdgePipeline` (clock alignment, poser, the
  sensor_msgs/Imu builder, the MCAP recorder). A frame's fields are also mutated with its CRC
  recomputed (NaN, zero quaternions, extreme counters, unknown tags, several packets in a frame).
  Promise: the parser never raises; a bad sample is dropped and counted (`invalid_samples`). A
  crash is the reader losing its port (an exception it caught), a raising callback, a dead reader
  or pipeline thread; a broken promise is a byte that never reaches the parser, a decoded packet
  neither delivered nor counted, more than a frame's bytes held back, or a capture that does not
  hold every sample delivered.
- cdr: the CDR payload of every message type the project records (shared/topics.py), decoded by
  `shared.messages.decode` and read by the readers the backend applies to it. Promise: ValueError.
- mcap: small captures written by the real `McapRecorder` (uncompressed and zstd chunks),
  mutated as files (and inside chunks with the chunk CRC recomputed, so damaged messages reach the
  decoders), read to the end by the backend's `CaptureReader` (`McapSource`, `iter_checked_messages`),
  and a quarter of them by `edge-agent info` too. Promise: ValueError or FileNotFoundError (what the
  command lines print as one line); a chunk whose bytes were changed is reported damaged.
- answer: chat completions (JSON bodies and their caption / JSON answer text) served by a local
  HTTP server to the real `ChatClient` behind the four endpoint providers, and the answer texts
  given to `parse_caption` and `parse_answer`. Promise: a provider never raises on an answer (it
  falls back and counts), `parse_answer` raises only AnswerError, `parse_caption` never raises.

Every case runs under a watchdog (`--timeout-s`, a hang when exceeded) and resident memory is
sampled at the start and every 10^4 cases. Failures are listed with the seed and case that
reproduce them, and their inputs are saved under --failures-dir.
"""

from __future__ import annotations

import argparse
import array
import dataclasses
import faulthandler
import json
import logging
import math
import os
import random
import resource
import shutil
import signal
import struct
import sys
import tempfile
import threading
import time
import traceback
import warnings
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

from benchmarks.machine import describe_machine

TARGETS = ("ch110", "cdr", "mcap", "answer")
DEFAULT_CASES = 100_000
MEMORY_SAMPLE_EVERY = 10_000
MAX_SAVED_FAILURES = 50


# results ------------------------------------------------------------------------------------
@dataclass
class Failure:
    """One case that broke its promise."""

    target: str
    kind: str
    """"crash" (an exception not promised, or a dead reader), "hang" (over the timeout), or
    "contract" (no exception, but a promised property failed)."""
    seed: int
    case: int
    ops: list[str]
    error: str
    where: str = ""
    """The innermost frames of the traceback."""
    input_file: str = ""

    def line(self) -> str:
        return (f"{self.kind} in {self.target}, seed {self.seed} case {self.case} (ops {', '.join(self.ops)}): "
                f"{self.error}{' at ' + self.where if self.where else ''}"
                f"{'; input ' + self.input_file if self.input_file else ''}")


@dataclass
class TargetResult:
    target: str
    seed: int
    cases: int = 0
    crashes: int = 0
    hangs: int = 0
    contract: int = 0
    wall_s: float = 0.0
    case_ms_p50: float = 0.0
    case_ms_p99: float = 0.0
    case_ms_max: float = 0.0
    rss_mb: list[tuple[int, float]] = field(default_factory=list)
    """(cases done, resident MB) at the start and every MEMORY_SAMPLE_EVERY cases, and at the end."""
    max_rss_mb: float = 0.0
    """The process's peak resident memory (getrusage), setup included."""
    outcomes: dict[str, int] = field(default_factory=dict)
    """What the cases came to (rejected with which error, accepted, how far they reached)."""
    failures: list[Failure] = field(default_factory=list)
    """The first failures (all are counted)."""

    @property
    def failed(self) -> int:
        return self.crashes + self.hangs + self.contract

    @property
    def rss_start_mb(self) -> float:
        return self.rss_mb[0][1] if self.rss_mb else 0.0

    @property
    def rss_end_mb(self) -> float:
        return self.rss_mb[-1][1] if self.rss_mb else 0.0

    @property
    def rss_peak_mb(self) -> float:
        return max((mb for _, mb in self.rss_mb), default=0.0)

    def summary(self) -> str:
        return (f"{self.target}: {self.cases} cases, {self.crashes} crashes, {self.hangs} hangs, "
                f"{self.contract} contract failures; {self.wall_s:.0f} s wall "
                f"(case p50 {self.case_ms_p50:.2f} ms, p99 {self.case_ms_p99:.2f} ms, max {self.case_ms_max:.1f} ms); "
                f"RSS start {self.rss_start_mb:.1f} MB, end {self.rss_end_mb:.1f} MB, peak sampled {self.rss_peak_mb:.1f} MB "
                f"(process peak {self.max_rss_mb:.1f} MB)")


class CaseHang(BaseException):
    """Raised by the watchdog in a case that ran past the timeout."""


class Broken(Exception):
    """A case broke its promise without an exception of its own (a contract failure or a dead reader)."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def rss_mb() -> float:
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        import psutil  # not Linux

        return psutil.Process().memory_info().rss / 2**20


def peak_rss_mb() -> float:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10


def _where(exc: BaseException) -> str:
    frames = traceback.extract_tb(exc.__traceback__)[-3:]
    return " <- ".join(f"{Path(f.filename).name}:{f.lineno} {f.name}" for f in reversed(frames))


def _clip(text: str, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


# mutations ----------------------------------------------------------------------------------
_U8 = (0, 1, 0x7F, 0x80, 0xFF)
_EXTREMES = {
    1: (0, 1, 0x7F, 0x80, 0xFF),
    2: (0, 1, 0x7FFF, 0x8000, 0xFFFF),
    4: (0, 1, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF),
    8: (0, 1, 2**31, 2**32, 2**62, 2**63 - 1, 2**63, 2**64 - 1),
}


def set_uint(data: bytearray, offset: int, width: int, value: int) -> None:
    data[offset:offset + width] = (value % 2**(8 * width)).to_bytes(width, "little")


def extreme_for(rng: random.Random, width: int, current: int, room: int) -> int:
    """A value for a length field: an extreme of its width, or one near what it holds or what remains."""
    choices = list(_EXTREMES[width]) + [current - 1, current + 1, current * 2, room, room + 1, max(room - 1, 0)]
    return rng.choice(choices) % 2**(8 * width)


def mutate_bytes(rng: random.Random, data: bytes, ops: list[str], others: list[bytes] = (),
                 length_fields: list[tuple[int, int]] = (), in_place: bool = False) -> bytes:
    """One generic byte-level mutation; appends its name to `ops`. `in_place` keeps the length."""
    buf = bytearray(data)
    kinds = ["bitflip", "byte", "length"] if in_place else [
        "bitflip", "bitflip", "byte", "insert", "delete", "truncate", "splice", "garbage", "repeat", "length"]
    kind = rng.choice(kinds)
    if kind == "length" and not length_fields:
        kind = "bitflip"
    if not buf and kind in ("bitflip", "byte", "delete", "truncate", "repeat", "length"):
        kind = "garbage" if not in_place else "none"
    if kind == "none":
        return data
    if kind == "bitflip":
        for _ in range(rng.choice((1, 1, 1, 2, 4, 8))):
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
    elif kind == "byte":
        for _ in range(rng.choice((1, 1, 2, 4))):
            buf[rng.randrange(len(buf))] = rng.choice(_U8) if rng.random() < 0.5 else rng.randrange(256)
    elif kind == "insert":
        at = rng.randrange(len(buf) + 1)
        if buf and rng.random() < 0.5:
            start = rng.randrange(len(buf))
            chunk = bytes(buf[start:start + rng.randint(1, 64)])
        else:
            chunk = rng.randbytes(rng.randint(1, 64))
        buf[at:at] = chunk
    elif kind == "delete":
        start = rng.randrange(len(buf))
        del buf[start:start + rng.randint(1, min(64, len(buf)))]
    elif kind == "truncate":
        del buf[rng.randrange(len(buf)):]
    elif kind == "splice":
        other = rng.choice(others) if others else bytes(buf)
        cut, other_cut = rng.randrange(len(buf) + 1), rng.randrange(len(other) + 1)
        buf = buf[:cut] + other[other_cut:]
    elif kind == "garbage":
        size = rng.choice((0, 1, 2, 5, 16, 64, len(buf), 2 * len(buf) + 1))
        buf = bytearray(rng.randbytes(size))
    elif kind == "repeat":
        start = rng.randrange(len(buf))
        chunk = bytes(buf[start:start + rng.randint(1, 32)])
        at = rng.randrange(len(buf) + 1)
        buf[at:at] = chunk * rng.choice((2, 3, 10, 100, 1000))
    elif kind == "length":
        offset, width = rng.choice(list(length_fields))
        if offset + width <= len(buf):
            current = int.from_bytes(buf[offset:offset + width], "little")
            set_uint(buf, offset, width, extreme_for(rng, width, current, len(buf) - offset - width))
    ops.append(kind)
    return bytes(buf)


def some(rng: random.Random) -> int:
    """How many mutations a case gets: mostly one or two."""
    return rng.choice((1, 1, 1, 2, 2, 3, 4))


# the harness -------------------------------------------------------------------------------
class Target:
    """One fuzz target: setup(), then case(rng, index, ops) per case (raise to fail), teardown()."""

    name = ""
    allowed: tuple[type[BaseException], ...] = ()
    uses_alarm = True
    """Whether the watchdog interrupts the case with SIGALRM (in-process targets); the ch110 target
    times its own waits instead."""

    def __init__(self, timeout_s: float, workdir: Path) -> None:
        self.timeout_s = timeout_s
        self.workdir = workdir
        self.outcomes: Counter = Counter()
        self.last_input: bytes | None = None
        """The bytes of the current case, saved when it fails."""

    def setup(self) -> None: ...

    def case(self, rng: random.Random, index: int, ops: list[str]) -> None:
        raise NotImplementedError

    def after_failure(self) -> None:
        """Put the target back into a usable state after a crash or hang."""

    def teardown(self) -> list[Broken]:
        """End the target; promises checked over the whole run come back as failures."""
        return []

    def outcome(self, label: str) -> None:
        self.outcomes[label] += 1

    def reject(self, exc: BaseException) -> None:
        self.outcome(f"rejected: {type(exc).__name__}")


def run_target(target: Target, seed: int, cases: int, first_case: int = 0, progress: bool = True,
               failures_dir: Optional[Path] = None, echo: Callable[[str], None] = print) -> TargetResult:
    result = TargetResult(target=target.name, seed=seed)
    # Case times, allocated before the first memory sample: a list of 10^5 floats would itself add 3 MB.
    times = array.array("d", bytes(8 * cases))
    alarm = target.uses_alarm and threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer")
    previous_handler = None
    if alarm:
        def on_alarm(signum, frame):
            raise CaseHang(f"case ran past {target.timeout_s:g} s")
        previous_handler = signal.signal(signal.SIGALRM, on_alarm)
    outer_timer = signal.getitimer(signal.ITIMER_REAL) if alarm else (0.0, 0.0)  # e.g. pytest-timeout's
    hard_armed = 0.0
    started = time.monotonic()
    last_line = started
    result.rss_mb.append((0, rss_mb()))

    def record(kind: str, index: int, ops: list[str], error: str, where: str = "") -> None:
        counter = {"crash": "crashes", "hang": "hangs", "contract": "contract"}[kind]
        setattr(result, counter, getattr(result, counter) + 1)
        failure = Failure(target.name, kind, seed, index, list(ops), error, where)
        if len(result.failures) < MAX_SAVED_FAILURES:
            if failures_dir is not None and target.last_input is not None:
                failures_dir.mkdir(parents=True, exist_ok=True)
                path = failures_dir / f"{target.name}-seed{seed}-case{index}.bin"
                path.write_bytes(target.last_input)
                failure.input_file = str(path)
            result.failures.append(failure)
            echo(f"  FAIL {failure.line()}")

    try:
        for index in range(first_case, first_case + cases):
            now = time.monotonic()
            if now - hard_armed > 0.5:  # a hang that even SIGALRM cannot break ends the run with a traceback
                faulthandler.dump_traceback_later(4 * target.timeout_s + 5, exit=True)
                hard_armed = now
            rng = random.Random(f"{seed}/{target.name}/{index}")
            ops: list[str] = []
            target.last_input = None
            t0 = time.perf_counter()
            failed = False
            try:
                if alarm:
                    signal.setitimer(signal.ITIMER_REAL, target.timeout_s)
                try:
                    target.case(rng, index, ops)
                finally:
                    if alarm:
                        signal.setitimer(signal.ITIMER_REAL, 0)
            except CaseHang as exc:
                record("hang", index, ops, str(exc), _where(exc))
                failed = True
            except Broken as exc:
                record(exc.kind, index, ops, str(exc))
                failed = True
            except Exception as exc:  # not among the promised errors (case() handles those)
                record("crash", index, ops, f"{type(exc).__name__}: {_clip(exc)}", _where(exc))
                failed = True
            elapsed = time.perf_counter() - t0
            if elapsed > target.timeout_s and not failed:
                record("hang", index, ops, f"case took {elapsed:.1f} s (over {target.timeout_s:g} s)")
                failed = True
            if failed:
                target.after_failure()
            done = index - first_case + 1
            times[done - 1] = elapsed
            result.cases = done
            if done % MEMORY_SAMPLE_EVERY == 0:
                result.rss_mb.append((done, rss_mb()))
            now = time.monotonic()
            if progress and (done % MEMORY_SAMPLE_EVERY == 0 or now - last_line >= 30 or done == cases):
                last_line = now
                rate = done / max(now - started, 1e-9)
                echo(f"  [{target.name}] {done}/{cases} cases ({rate:.0f}/s, ETA {(cases - done) / max(rate, 1e-9):.0f} s): "
                     f"{result.crashes} crashes, {result.hangs} hangs, {result.contract} contract; RSS {rss_mb():.1f} MB")
    finally:
        faulthandler.cancel_dump_traceback_later()
        if alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous_handler)
            if outer_timer[0] > 0:  # give back the rest of a timer that was running before
                signal.setitimer(signal.ITIMER_REAL, max(outer_timer[0] - (time.monotonic() - started), 0.001),
                                 outer_timer[1])
        for broken in target.teardown():
            record(broken.kind, first_case + result.cases - 1, ["(whole run)"], str(broken))
    result.wall_s = time.monotonic() - started
    if result.rss_mb[-1][0] != result.cases:
        result.rss_mb.append((result.cases, rss_mb()))
    result.max_rss_mb = peak_rss_mb()
    if result.cases:
        ordered = sorted(times[:result.cases])
        result.case_ms_p50 = 1000 * ordered[len(ordered) // 2]
        result.case_ms_p99 = 1000 * ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
        result.case_ms_max = 1000 * ordered[-1]
    result.outcomes = dict(sorted(target.outcomes.items(), key=lambda kv: -kv[1]))
    return result


# target: CDR --------------------------------------------------------------------------------
def recorded_messages() -> list[tuple[str, str, bytes]]:
    """(topic, msgtype, cdr) of valid messages of every topic the project records (shared/topics.py)."""
    import cv2
    import numpy as np

    from shared import frames, messages, topics
    from shared.camera import CameraIntrinsics
    from shared.se3 import Pose

    stamp = 1_700_000_000_123_456_789
    rgb = np.zeros((6, 8, 3), np.uint8)
    rgb[:, :4] = (200, 30, 90)
    ok, jpeg = cv2.imencode(".jpg", rgb)
    assert ok
    depth = (np.arange(48, dtype=np.uint16).reshape(6, 8) * 37 + 500).astype(np.uint16)
    instance = (np.arange(48, dtype=np.uint16).reshape(6, 8) % 3).astype(np.uint16)
    intrinsics = CameraIntrinsics(width=8, height=6, fx=6.1, fy=6.2, cx=3.5, cy=2.5, distortion=[0.1, -0.02, 0.0, 0.001, 0.0])
    pose = Pose.from_xyzw([1.5, -0.25, 0.75], [0.0, 0.0, 0.38268343, 0.92387953])
    extrinsics = frames.Extrinsics()
    diag = messages.Diagnostic
    out = [
        (topics.COLOR_IMAGE, messages.compressed_image(stamp, frames.CAMERA_OPTICAL, "jpeg", jpeg.tobytes())),
        (topics.DEPTH_IMAGE, messages.depth_image_16uc1(stamp, frames.CAMERA_OPTICAL, depth)),
        (topics.SIM_INSTANCE, messages.depth_image_16uc1(stamp, frames.CAMERA_OPTICAL, instance)),
        (topics.CAMERA_INFO, messages.camera_info(stamp, frames.CAMERA_OPTICAL, intrinsics)),
        (topics.IMU, messages.imu(stamp, frames.IMU, [0.1, -0.2, 9.79], [0.01, 0.0, -0.3], orientation_xyzw=[0, 0, 0.6, 0.8])),
        (topics.IMU, messages.imu(stamp, frames.IMU, [0.0, 0.0, 9.81], [0.0, 0.0, 0.1])),
        (topics.LIO_ODOMETRY, messages.odometry(stamp, frames.LIO_WORLD, frames.LIO_BODY, pose, [0.3, 0, 0], [0, 0, 0.2])),
        (topics.CHASSIS_ODOMETRY, messages.odometry(stamp, frames.ODOM, frames.BASE_LINK, pose, [0.5, 0, 0], [0, 0, -0.1])),
        (topics.CHASSIS_BATTERY, messages.battery_state(stamp, frames.BASE_LINK, 25.6, percentage=0.9, temperature=28.0)),
        (topics.CHASSIS_DIAGNOSTICS, messages.diagnostic_array(stamp, [diag(
            name="scout_mini: base", level=messages.DiagnosticLevel.OK, message="can mode",
            values={"control_mode": "can", "error_code": "0x0000"})])),
        (topics.CMD_VEL, messages.twist_stamped(stamp, frames.BASE_LINK, [0.5, 0, 0], [0, 0, 0.3])),
        (topics.CAMERA_POSE, messages.pose_stamped(stamp, frames.MAP, pose)),
        (topics.CAMERA_POSE_STATUS, messages.diagnostic_array(stamp, [diag(
            name="camera pose", level=messages.DiagnosticLevel.WARN, message="imu_propagated",
            values={"method": "imu_propagated", "gap_ms": "140.0"})])),
        (topics.AGENT_HEALTH, messages.diagnostic_array(stamp, [
            diag(name="imu", level=messages.DiagnosticLevel.OK, message="200.0 Hz", hardware_id="ch110",
                 values={"rate_hz": "200.0", "dropped": "0"}),
            diag(name="disk", level=messages.DiagnosticLevel.ERROR, message="low", values={"free_gb": "0.9"})])),
        (topics.TF, messages.tf_message([
            messages.transform_stamped(stamp, frames.MAP, frames.ODOM, Pose.identity()),
            messages.transform_stamped(stamp, frames.ODOM, frames.BASE_LINK, pose)])),
        (topics.TF_STATIC, messages.tf_message([
            messages.transform_stamped(stamp, frames.BASE_LINK, frames.CAMERA_OPTICAL, extrinsics.T_base_camera()),
            messages.transform_stamped(stamp, frames.BASE_LINK, frames.IMU, extrinsics.T_base_imu())])),
    ]
    recorded = {t.name for t, _ in out}
    missing = [t.name for t in topics.ALL_TOPICS if t.name not in recorded]
    assert not missing, f"the CDR fuzz has no message for {missing}"
    return [(topic.name, topic.msgtype, messages.encode(msg)) for topic, msg in out]


def cdr_length_fields(data: bytes) -> list[tuple[int, int]]:
    """4-aligned uint32s (CDR aligns from byte 4, after the encapsulation header) whose value could
    be a string or sequence length: the length fields, and a few numbers that look like them."""
    fields = []
    for offset in range(4, len(data) - 3, 4):
        value = int.from_bytes(data[offset:offset + 4], "little")
        if 0 < value <= len(data) - offset - 4:
            fields.append((offset, 4))
    return fields


def read_message(msgtype: str, msg: Any) -> str:
    """What the backend and the agent's tools read from a decoded message; ValueError when unusable."""
    from shared import messages

    if msgtype != "tf2_msgs/msg/TFMessage":  # the one recorded type without a header
        messages.stamp_ns(msg)
    if msgtype == "sensor_msgs/msg/CompressedImage":
        bytes(msg.data)
        str(msg.format)
    elif msgtype == "sensor_msgs/msg/Image":
        messages.depth_from_image(msg)
    elif msgtype == "sensor_msgs/msg/CameraInfo":
        messages.intrinsics_from_camera_info(msg)
    elif msgtype == "sensor_msgs/msg/Imu":
        messages.imu_orientation_xyzw(msg)
        messages.vector3_to_array(msg.linear_acceleration)
        messages.vector3_to_array(msg.angular_velocity)
    elif msgtype in ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped"):
        messages.pose_from_msg(msg)
    elif msgtype == "tf2_msgs/msg/TFMessage":
        for transform in msg.transforms:
            messages.stamp_ns(transform)
            messages.pose_from_msg(transform)
    elif msgtype == "diagnostic_msgs/msg/DiagnosticArray":
        for status in msg.status:
            int(status.level)
            {kv.key: kv.value for kv in status.values}
    return "read"


class CdrTarget(Target):
    name = "cdr"
    allowed = (ValueError,)

    def setup(self) -> None:
        self.bases = recorded_messages()
        self.fields = [cdr_length_fields(data) for _, _, data in self.bases]

    def case(self, rng: random.Random, index: int, ops: list[str]) -> None:
        from backend.ingest.sources import header_stamp_ns
        from shared import messages

        which = rng.randrange(len(self.bases))
        topic, msgtype, data = self.bases[which]
        base_size = len(data)
        others = [d for t, m, d in self.bases if m == msgtype] + [rng.choice(self.bases)[2]]
        ops.append(topic)
        for _ in range(some(rng)):
            if rng.random() < 0.15:  # the encapsulation header: endianness and options
                buf = bytearray(data)
                if len(buf) >= 4:
                    buf[rng.randrange(4)] = rng.choice((0, 1, 2, 3, 0xFF))
                data = bytes(buf)
                ops.append("encapsulation")
            else:
                # The length fields are where they were only while the size is unchanged.
                data = mutate_bytes(rng, data, ops, others, self.fields[which] if len(data) == base_size else ())
                if ops[-1] == "garbage" and rng.random() < 0.5:  # past the encapsulation header
                    data = self.bases[which][2][:4] + data[4:]
                    ops[-1] = "garbage after the header"
        self.last_input = data
        stamp = header_stamp_ns(data, msgtype)  # promised: an int or None, never an exception
        if stamp is not None and not isinstance(stamp, int):
            raise Broken("contract", f"header_stamp_ns gave {stamp!r}")
        try:
            msg = messages.decode(data, msgtype)
        except ValueError as exc:
            self.reject(exc)
            return
        try:
            self.outcome(f"decoded, {read_message(msgtype, msg)}")
        except ValueError as exc:
            self.outcome(f"decoded, unusable: {type(exc).__name__}")


# target: CH110 through a pseudo-terminal ---------------------------------------------------
_HI91 = struct.Struct("<BHbfI3f3f3f3f4f")
_FLOAT_FIELDS = {"pressure": (4, 1), "acc": (12, 3), "gyr": (24, 3), "mag": (36, 3), "euler": (48, 3), "quat": (60, 4)}
_SPECIAL_FLOATS = (math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, 3.4028235e38, -3.4028235e38, 1e-45, 1e30, 2.0, -1.0)


def ch110_packets(count: int = 2000):
    """`count` consecutive packets of the simulated CH110 (shared.sim.imu) on a 2 m circle."""
    import numpy as np

    from edge_agent.sensors.ch110 import Ch110Packet
    from shared.frames import Extrinsics
    from shared.sim.imu import ImuConfig, simulate_imu, to_ch110_units
    from shared.sim.trajectory import Trajectory

    duration_s = (count - 1) / 200.0
    stream = simulate_imu(Trajectory.circle(duration_s + 1.0, radius_m=2.0, speed_mps=0.6), Extrinsics(),
                          ImuConfig(rate_hz=200.0), duration_s, np.random.default_rng(7))
    r = to_ch110_units(stream)
    return [Ch110Packet(main_status=0, temperature_c=31, air_pressure_pa=101325.0, system_time_ms=int(r.timestamp_ms[i]),
                        acc_g=r.acc_g[i], gyr_dps=r.gyr_dps[i], mag_ut=r.mag_ut[i], euler_deg=r.euler_deg[i],
                        quat_wxyz=r.quat_wxyz[i]) for i in range(count)]


def _frame(payload: bytes, length: int | None = None) -> bytearray:
    from edge_agent.sensors.ch110 import SYNC, frame_crc

    header4 = SYNC + struct.pack("<H", len(payload) if length is None else length)
    return bytearray(header4 + struct.pack("<H", frame_crc(header4, payload)) + payload)


def _resign(frame: bytearray) -> None:
    """Recompute a frame's CRC over its (possibly mutated) header and payload."""
    from edge_agent.sensors.ch110 import frame_crc

    if len(frame) >= 6:
        struct.pack_into("<H", frame, 4, frame_crc(bytes(frame[:4]), bytes(frame[6:])))


def ch110_field_mutation(rng: random.Random, payload: bytearray, ops: list[str]) -> None:
    """A CRC-valid kind of damage: one field of a 0x91 payload set to what a broken device might send."""
    kind = rng.choice(("float", "float", "quat", "status", "temperature", "time", "tag"))
    if kind == "float":
        name = rng.choice(list(_FLOAT_FIELDS))
        offset, size = _FLOAT_FIELDS[name]
        struct.pack_into("<f", payload, offset + 4 * rng.randrange(size), rng.choice(_SPECIAL_FLOATS))
        kind = f"field {name}"
    elif kind == "quat":
        quat = rng.choice(((0, 0, 0, 0), (2, 0, 0, 0), (1.0005, 0, 0, 0), (1.01, 0, 0, 0), (0.5, 0.5, 0.5, 0.5),
                           (-1, 0, 0, 0), (1e-30, 0, 0, 0), (1e20, 1e20, 0, 0)))
        struct.pack_into("<4f", payload, 60, *quat)
        kind = f"quat {quat}"
    elif kind == "status":
        struct.pack_into("<H", payload, 1, rng.choice((0, 0xFFFF, rng.randrange(65536))))
    elif kind == "temperature":
        struct.pack_into("<b", payload, 3, rng.choice((-128, 127, 0)))
    elif kind == "time":
        struct.pack_into("<I", payload, 8, rng.choice((0, 1, 2**31, 2**32 - 1, rng.randrange(2**32))))
    elif kind == "tag":
        payload[0] = rng.choice((0x00, 0x90, 0x92, 0xFF, rng.randrange(256)))
    ops.append(kind)


class Ch110Target(Target):
    """The CH110 path end to end: pty -> Ch110Imu (pyserial, reader thread, parser) -> EdgePipeline."""

    name = "ch110"
    uses_alarm = False

    def setup(self) -> None:
        from edge_agent.sensors.ch110 import encode_payload

        self.payloads = [encode_payload(p) for p in ch110_packets()]
        self.rigs = 0
        self.total_samples = 0
        self.total_recorded = 0
        self.invalid: Counter = Counter()
        self.broken_at_end: list[Broken] = []
        self._start()

    def _start(self) -> None:
        import tty

        from edge_agent.config import AgentConfig
        from edge_agent.pipeline import EdgePipeline
        from edge_agent.sensors.ch110_serial import Ch110Config, Ch110Imu
        from shared.sim.imu import CH110_G_MPS2

        self.rigs += 1
        rig = self.workdir / f"rig{self.rigs}"
        rig.mkdir(parents=True)
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.link = rig / "ch110"
        os.symlink(os.ttyname(self.slave), self.link)
        config = AgentConfig(camera="none", imu="ch110", odometry="none")
        config.ch110 = Ch110Config(port=str(self.link), baud=460800, read_timeout_s=0.02, reconnect_interval_s=0.05,
                                   stale_timeout_s=3600.0, g_mps2=CH110_G_MPS2)
        config.recorder.output_dir = rig
        config.recorder.capture_name = "capture"
        config.health.console = False
        self.driver = Ch110Imu(config.ch110)
        self.pipeline = EdgePipeline(config, [self.driver])
        self.stop_event = threading.Event()
        self.pipeline_error: list[BaseException] = []
        self.summary = None

        def work() -> None:
            try:
                self.summary = self.pipeline.run(self.stop_event)
            except BaseException as exc:  # the agent's worker died: the capture ends here
                self.pipeline_error.append(exc)

        self.worker = threading.Thread(target=work, name="fuzz-edge-pipeline", daemon=True)
        self.worker.start()
        self.written = 0
        self.samples_before = 0
        deadline = time.monotonic() + 10
        while not self.driver.stats.connected:
            if time.monotonic() > deadline:
                raise RuntimeError("the CH110 driver did not open the pseudo-terminal")
            time.sleep(0.005)

    def _stop(self) -> None:
        self.stop_event.set()
        self.worker.join(timeout=30)
        self.total_samples += self.driver.stats.samples
        self.invalid.update(self.driver.invalid_samples)
        if self.summary is not None:
            recorded = self.summary.messages_per_topic.get("/imu/data", 0)
            self.total_recorded += recorded
            if not self.pipeline_error and recorded != self.driver.stats.samples:
                self.broken_at_end.append(Broken("contract", f"rig {self.rigs}: the driver delivered "
                                                 f"{self.driver.stats.samples} samples, the capture holds {recorded} IMU messages"))
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        shutil.rmtree(self.workdir / f"rig{self.rigs}", ignore_errors=True)

    def _frames(self, rng: random.Random, index: int, ops: list[str]) -> bytes:
        count = rng.randint(1, 6)
        start = (index * 6) % (len(self.payloads) - 6)
        now_ms = time.monotonic_ns() // 1_000_000
        payloads = []
        for i in range(count):  # a device whose ms counter runs with the host clock
            payload = bytearray(self.payloads[start + i])
            struct.pack_into("<I", payload, 8, (now_ms + 5 * i) % 2**32)
            payloads.append(payload)
        frames = [_frame(bytes(p)) for p in payloads]
        for _ in range(some(rng)):
            i = rng.randrange(len(frames))
            choice = rng.random()
            if choice < 0.35:  # a CRC-valid frame with a bad field
                payload = bytearray(frames[i][6:])
                if len(payload) >= 76:
                    ch110_field_mutation(rng, payload, ops)
                    frames[i][6:] = payload
                    _resign(frames[i])
                else:
                    ops.append("skip")
            elif choice < 0.45:  # a CRC-valid frame whose payload was mangled, or several packets in one
                if rng.random() < 0.5:
                    payload = mutate_bytes(rng, bytes(frames[i][6:]), ops, [bytes(p) for p in payloads])[:0xFFFF]
                    ops.append("resigned")
                else:
                    extra = rng.choice((bytes(payloads[0]), bytes(payloads[0][:rng.randrange(76)]), b"\x91", b"\x00" * 3))
                    payload = bytes(frames[i][6:]) + extra
                    ops.append(f"two packets ({len(extra)} extra bytes)")
                if payload:
                    frames[i] = _frame(payload)
            elif choice < 0.55 and len(frames[i]) >= 6:  # the length field at an extreme, CRC over what it claims or not
                value = rng.choice((0, 1, 75, 77, 152, 505, 506, 507, 0xFFFF))
                struct.pack_into("<H", frames[i], 2, value)
                if rng.random() < 0.5:
                    _resign(frames[i])
                ops.append(f"length {value}")
            else:  # byte damage to the stream (the parser must resynchronise)
                stream = b"".join(frames)
                frames = [bytearray(mutate_bytes(rng, stream, ops, [bytes(f) for f in frames],
                                                 [(j * 82 + 2, 2) for j in range(len(frames))]))]
        return b"".join(bytes(f) for f in frames)

    def _alive(self) -> None:
        if self.pipeline_error:
            exc = self.pipeline_error[0]
            raise Broken("crash", f"the edge pipeline died: {type(exc).__name__}: {_clip(exc)} at {_where(exc)}")
        if not self.worker.is_alive():
            raise Broken("crash", "the edge pipeline stopped")
        thread = self.driver._thread
        if thread is None or not thread.is_alive():
            raise Broken("crash", "the CH110 reader thread died")

    def case(self, rng: random.Random, index: int, ops: list[str]) -> None:
        from edge_agent.sensors.ch110 import HEADER_SIZE

        data = self._frames(rng, index, ops)
        self.last_input = data
        driver = self.driver
        disconnects, callback_errors = driver.disconnects, driver.callback_errors
        invalid_before = sum(driver.invalid_samples.values())
        view = memoryview(data)
        deadline = time.monotonic() + self.timeout_s
        while view:  # the master is non-blocking: a reader that stopped reading is a hang, not a stuck benchmark
            try:
                view = view[os.write(self.master, view):]
            except BlockingIOError:
                self._alive()
                if time.monotonic() > deadline:
                    raise Broken("hang", f"the pseudo-terminal took no more bytes for {self.timeout_s:g} s") from None
                time.sleep(0.0005)
        self.written += len(data)
        while True:  # every byte written reaches the parser, every packet it decodes becomes a sample or is
            # counted as dropped, and the pipeline takes every sample
            stats = driver.parser_stats()
            accounted = driver.stats.samples + sum(driver.invalid_samples.values()) + driver.callback_errors
            if (stats.bytes_fed == self.written and stats.packets == accounted
                    and self.pipeline.counters["imu"].received == driver.stats.samples
                    and not len(self.pipeline.queues["imu"])):
                break
            self._alive()
            if time.monotonic() > deadline:
                kind = "contract" if stats.bytes_fed == self.written else "hang"
                raise Broken(kind, f"after {self.timeout_s:g} s the parser has {stats.bytes_fed} of {self.written} bytes "
                                   f"and decoded {stats.packets} packets; {driver.stats.samples} samples were delivered, "
                                   f"{accounted - driver.stats.samples} dropped, the pipeline took "
                                   f"{self.pipeline.counters['imu'].received}")
            time.sleep(0.0002)
        self._alive()
        if driver.disconnects != disconnects:
            raise Broken("crash", f"the reader lost the port: {driver.stats.last_error}")
        if driver.callback_errors != callback_errors:
            raise Broken("crash", f"the pipeline's callback raised: {driver.stats.last_error}")
        pending = stats.bytes_fed - stats.bytes_in_frames - stats.bytes_skipped
        if not 0 <= pending < HEADER_SIZE + driver.config.max_payload_size:
            raise Broken("contract", f"the parser holds {pending} bytes back (its counters: {stats})")
        delivered = driver.stats.samples - self.samples_before
        self.samples_before = driver.stats.samples
        dropped = sum(driver.invalid_samples.values()) - invalid_before
        self.outcome("samples delivered" if delivered else "no sample")
        if dropped:
            self.outcome("bad samples dropped")

    def after_failure(self) -> None:
        self._stop()
        self._start()

    def teardown(self) -> list[Broken]:
        self._stop()
        self.outcomes["total samples delivered"] = self.total_samples
        self.outcomes["total samples recorded"] = self.total_recorded
        for reason, count in self.invalid.items():
            self.outcomes[f"total dropped: {reason}"] = count
        return self.broken_at_end


def reason_words(exc: BaseException, root: Path) -> str:
    """The first words of an error, without paths and numbers: a label that groups like errors."""
    import re

    text = re.sub(r"\S*" + re.escape(str(root)) + r"\S*", "FILE", str(exc))
    text = re.sub(r"\d+", "N", text)
    if " holds " in text:  # "topic /x holds <a damaged type name>, expected ..."
        text = text.split(" holds ")[0] + " holds another type"
    return " ".join(text.split()[:7])


# target: MCAP -------------------------------------------------------------------------------
_OP_CHUNK, _OP_DATA_END, _OP_FOOTER = 0x06, 0x0F, 0x02


def write_small_capture(directory: Path, name: str, compression: str) -> Path:
    """A small capture written by the real McapRecorder: 1 s of IMU (50 Hz), odometry and TF (10 Hz),
    5 posed RGB-D frames of 32x24 with camera_info and pose status, static TF; 4 KiB chunks."""
    import cv2
    import numpy as np

    from shared.capture.recorder import McapRecorder, RecorderConfig
    from shared import frames, messages, topics
    from shared.camera import CameraIntrinsics
    from shared.se3 import Pose

    t0, second = 1_700_000_000_000_000_000, 1_000_000_000
    width, height = 32, 24
    intrinsics = CameraIntrinsics(width=width, height=height, fx=30.0, fy=30.0, cx=15.5, cy=11.5)
    out: list[tuple[int, Any, Any, int]] = []
    extrinsics = frames.Extrinsics()
    out.append((t0 + 1_000_000, topics.TF_STATIC, messages.tf_message([
        messages.transform_stamped(t0, frames.BASE_LINK, frames.CAMERA_OPTICAL, extrinsics.T_base_camera()),
        messages.transform_stamped(t0, frames.BASE_LINK, frames.IMU, extrinsics.T_base_imu())]), t0))
    for i in range(50):
        stamp = t0 + i * second // 50
        out.append((stamp + 2_000_000, topics.IMU, messages.imu(stamp, frames.IMU, [0.0, 0.1, 9.81], [0.0, 0.0, 0.1],
                                                                 orientation_xyzw=[0, 0, 0, 1]), stamp))
    for i in range(10):
        stamp = t0 + i * second // 10
        pose = Pose.from_xyzw([0.05 * i, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
        out.append((stamp + 30_000_000, topics.LIO_ODOMETRY, messages.odometry(stamp, frames.LIO_WORLD, frames.LIO_BODY, pose), stamp))
        out.append((stamp + 31_000_000, topics.TF, messages.tf_message([
            messages.transform_stamped(stamp, frames.MAP, frames.ODOM, Pose.identity()),
            messages.transform_stamped(stamp, frames.ODOM, frames.BASE_LINK, pose)]), stamp))
    for i in range(5):
        stamp = t0 + i * second // 5 + 1_000_000
        rgb = np.zeros((height, width, 3), np.uint8)
        rgb[:, : 4 + 5 * i] = (40 * i, 200, 90)
        ok, jpeg = cv2.imencode(".jpg", rgb)
        assert ok
        depth = np.full((height, width), 1000 + 10 * i, np.uint16)
        out.append((stamp + 20_000_000, topics.COLOR_IMAGE, messages.compressed_image(stamp, frames.CAMERA_OPTICAL, "jpeg", jpeg.tobytes()), stamp))
        out.append((stamp + 21_000_000, topics.DEPTH_IMAGE, messages.depth_image_16uc1(stamp, frames.CAMERA_OPTICAL, depth), stamp))
        out.append((stamp + 21_500_000, topics.CAMERA_INFO, messages.camera_info(stamp, frames.CAMERA_OPTICAL, intrinsics), stamp))
        level = messages.DiagnosticLevel.ERROR if i == 3 else messages.DiagnosticLevel.OK
        if i != 3:
            out.append((stamp + 60_000_000, topics.CAMERA_POSE, messages.pose_stamped(
                stamp, frames.MAP, Pose.from_xyzw([0.02 * i, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])), stamp))
        out.append((stamp + 60_500_000, topics.CAMERA_POSE_STATUS, messages.diagnostic_array(
            stamp, [messages.Diagnostic(name="camera pose", level=level, message=level.name)]), stamp))
    out.sort(key=lambda item: item[0])
    recorder = McapRecorder(RecorderConfig(output_dir=directory, capture_name=name, chunk_size_bytes=4096,
                                           compression=compression))
    for log_time, topic, msg, stamp in out:
        recorder.write(topic, messages.encode(msg), log_time, stamp)
    recorder.close()
    return recorder.capture_dir


@dataclass
class McapLayout:
    """Where the records of an MCAP file are, for mutations that know the format."""

    records: list[tuple[int, int, int]]
    """(opcode, offset, length) of each top-level record."""
    chunks: list[dict[str, int]]
    """Per chunk: its record offset, the offsets of its fields, where its records are and how long."""
    inner: list[list[tuple[int, int, int]]]
    """Per uncompressed chunk: (opcode, absolute offset, length) of the records inside it."""
    summary_start: int
    """Offset of the first record after DataEnd."""
    length_fields: list[tuple[int, int]] = field(default_factory=list)


def mcap_layout(data: bytes) -> McapLayout:
    records: list[tuple[int, int, int]] = []
    chunks: list[dict[str, int]] = []
    inner: list[list[tuple[int, int, int]]] = []
    lengths: list[tuple[int, int]] = []
    summary_start = len(data)
    pos = 8
    while pos + 9 <= len(data):
        opcode, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        records.append((opcode, pos, length))
        lengths.append((pos + 1, 8))
        body = pos + 9
        if opcode == _OP_CHUNK:
            clen = int.from_bytes(data[body + 28:body + 32], "little")
            info = {"offset": pos, "uncompressed_size": body + 16, "crc": body + 24, "compression_length": body + 28,
                    "records_length": body + 32 + clen, "records": body + 40 + clen,
                    "records_size": int.from_bytes(data[body + 32 + clen:body + 40 + clen], "little"),
                    "compressed": int(clen > 0)}
            chunks.append(info)
            lengths += [(info["uncompressed_size"], 8), (info["compression_length"], 4), (info["records_length"], 8)]
            entries = []
            if not clen:
                at, end = info["records"], info["records"] + info["records_size"]
                while at + 9 <= end:
                    inner_opcode, inner_length = data[at], int.from_bytes(data[at + 1:at + 9], "little")
                    entries.append((inner_opcode, at, inner_length))
                    lengths.append((at + 1, 8))
                    at += 9 + inner_length
            inner.append(entries)
        elif opcode == _OP_DATA_END:
            summary_start = body + length
        pos = body + length
        if opcode == _OP_FOOTER:
            lengths += [(body, 8), (body + 8, 8)]
            break
    return McapLayout(records, chunks, inner, summary_start, lengths)


class McapTarget(Target):
    name = "mcap"
    allowed = (ValueError, FileNotFoundError)

    def setup(self) -> None:
        self.bases: list[tuple[bytes, McapLayout, str]] = []
        for compression in ("none", "zstd"):
            capture = write_small_capture(self.workdir / "bases", f"fuzz-{compression}", compression)
            files = sorted(capture.glob("*.mcap"))
            assert len(files) == 1, files
            self.metadata = (capture / "metadata.yaml").read_bytes()
            self.file_name = files[0].name
            data = files[0].read_bytes()
            self.bases.append((data, mcap_layout(data), compression))
            # The base capture must give frames, else every case would end in the same ValueError.
            from backend.ingest.capture_reader import CaptureReader

            frames = sum(1 for _ in CaptureReader(capture))
            assert frames >= 3, f"the base capture {capture} gives {frames} frames"
            self.outcomes[f"base {compression}: {len(data)} bytes, {len(self.bases[-1][1].chunks)} chunks, {frames} frames"] = 0
        self.capture = self.workdir / "case"
        self.capture.mkdir()

    def _chunk_inner_mutation(self, rng: random.Random, buf: bytearray, layout: McapLayout, ops: list[str],
                              resign: bool) -> bool:
        """Damage inside one uncompressed chunk, in place; with `resign` the chunk CRC is made to match."""
        candidates = [i for i, entries in enumerate(layout.inner) if entries]
        if not candidates:
            return False
        chunk = layout.chunks[rng.choice(candidates)]
        start, size = chunk["records"], chunk["records_size"]
        entries = layout.inner[layout.chunks.index(chunk)]
        opcode, at, length = rng.choice(entries)
        if opcode == 0x05 and length > 22 and rng.random() < 0.7:  # a message's CDR payload
            lo, hi = at + 9 + 22, at + 9 + length
            part = "message data"
        else:
            lo, hi = at, at + 9 + length
            part = f"record 0x{opcode:02x}"
        region = bytes(buf[lo:hi])
        fields = cdr_length_fields(region) if part == "message data" else [(1, 8)] + [(j, 4) for j in range(9, len(region) - 3)]
        mutated = region
        for _ in range(10):  # a mutation that changes nothing would make the "damaged chunk reported" check vacuous
            mutated = mutate_bytes(rng, region, ops, length_fields=fields, in_place=True)
            if mutated != region:
                break
        buf[lo:hi] = mutated
        if resign:
            set_uint(buf, chunk["crc"], 4, zlib.crc32(bytes(buf[start:start + size])))
        ops.append(f"in a chunk's {part}{', CRC recomputed' if resign else ''}")
        return mutated != region

    def case(self, rng: random.Random, index: int, ops: list[str]) -> None:
        from backend.ingest.capture_reader import CaptureReader

        which = rng.randrange(len(self.bases))
        data, layout, compression = self.bases[which]
        ops.append(compression)
        buf = bytearray(data)
        unsigned = signed_or_other = 0
        for n in range(some(rng)):
            choice = rng.random()
            if choice < 0.4:
                resign = rng.random() < 0.6
                changed = self._chunk_inner_mutation(rng, buf, layout, ops, resign)
                if resign:
                    signed_or_other += 1
                elif changed:
                    unsigned += 1
            elif choice < 0.55:  # a chunk's own fields: CRC (0 = not checked), sizes, compression name
                chunk = rng.choice(layout.chunks)
                what = rng.choice(("crc", "uncompressed_size", "records_length", "compression_length", "compression"))
                if what == "crc":
                    set_uint(buf, chunk["crc"], 4, rng.choice((0, rng.randrange(2**32))))
                elif what == "compression":
                    name = rng.choice((b"zstd", b"lz4\x00", b"none", b"\xff\xfe\xfd\xfc"))
                    if chunk["compressed"]:
                        buf[chunk["compression_length"] + 4:chunk["compression_length"] + 8] = name
                    else:
                        set_uint(buf, chunk["compression_length"], 4, rng.choice((1, 4, 2**32 - 1)))
                else:
                    width = 4 if what == "compression_length" else 8
                    current = int.from_bytes(buf[chunk[what]:chunk[what] + width], "little")
                    set_uint(buf, chunk[what], width, extreme_for(rng, width, current, len(buf) - chunk[what]))
                ops.append(f"chunk {what}")
                signed_or_other += 1
            elif choice < 0.65:  # the summary section and footer, in place
                lo = layout.summary_start
                region = mutate_bytes(rng, bytes(buf[lo:]), ops, length_fields=[
                    (o - lo, w) for o, w in layout.length_fields if o >= lo], in_place=True)
                buf[lo:] = region
                ops.append("in the summary")
                signed_or_other += 1
            else:  # the file as bytes (half of the time in place: a shifted file has no summary to find)
                fields = layout.length_fields if len(buf) == len(data) else []
                buf = bytearray(mutate_bytes(rng, bytes(buf), ops, [b for b, _, _ in self.bases], fields,
                                             in_place=rng.random() < 0.5))
                signed_or_other += 1
        # Only when nothing else happened: other damage may stop the read first, or re-sign that chunk.
        expect_damaged = unsigned > 0 and not signed_or_other
        mutated = bytes(buf)
        self.last_input = mutated
        path = self.capture / self.file_name
        path.write_bytes(mutated)
        metadata = self.metadata
        if rng.random() < 0.03:
            metadata = mutate_bytes(rng, metadata, ops, [b"files: 3\n", b"\x00\xff", b"- [", b"{{{"])
            ops.append("metadata.yaml")
        (self.capture / "metadata.yaml").write_bytes(metadata)
        source = path if rng.random() < 0.2 else self.capture
        if rng.random() < 0.25:  # `edge-agent info` reads the same files with the same chunk reader
            from shared.capture.info import capture_info, format_capture_info

            try:
                format_capture_info(capture_info(source))
                self.outcome("edge-agent info: read")
            except self.allowed as exc:
                self.outcome(f"edge-agent info: rejected: {type(exc).__name__}")
        try:
            reader = CaptureReader(source)
            frames = 0
            for frame in reader:
                frames += 1
                if frame.rgb.shape[:2] != frame.depth_m.shape:
                    raise Broken("contract", f"a frame's colour {frame.rgb.shape} and depth {frame.depth_m.shape} differ")
        except self.allowed as exc:
            self.outcome(f"rejected: {type(exc).__name__}: {reason_words(exc, self.workdir)}")
            return
        damaged = len(reader.source.damaged_chunks())
        if expect_damaged and not damaged:
            raise Broken("contract", "bytes inside a CRC-checked chunk were changed, and no chunk was reported damaged")
        bad_messages = sum(reader.stats.bad_messages.values())
        self.outcome(f"read to the end{', damaged chunks named' if damaged else ''}{', bad messages counted' if bad_messages else ''}"
                     f"{', frames' if frames else ', no frame'}")


# target: VLM / LLM answers -----------------------------------------------------------------
CAPTIONS = [
    "a red chair", "The object is a wooden desk.", "a laptop", "A white ceramic mug.", "potted plant",
    "The central object in the image is a black office chair.", "a 3-seat sofa", "tv/monitor", "a stack of books",
    "I cannot tell what this is.", "nothing", "unknown", "a bookcase\nIt has three shelves.", "**a lamp**",
    "\"a trash can\"", "`keyboard`", "a door frame", "wall", "The main object is a cardboard box on the floor.",
    "Sure! This is a small green cactus in a pot.",
]
JSON_ANSWERS = [
    '{"answer": "no", "category": null}', '{"answer": "yes", "category": "wall"}',
    'Here you go:\n```json\n{"answer": "yes", "category": "floor"}\n```',
    "{'answer': 'no', 'category': None,}",
    '{"object_tag": "mug", "reason": "synonyms", "possible_tags": ["mug", "cup"]}',
    '{"object_tag": "invalid", "reason": "no rule applies", "possible_tags": []}',
    '{"object_relation": "a on b", "reason": "the cup rests on the table"}',
    '```\n{"object_relation": "none of these", "reason": "far apart",}\n```',
    '{"object_relation": "near", "reason": "close by"}',
]
_TEXT_POOL = ["{", "}", "[", "]", '"', "'", "`", "```", "```json", ":", ",", "\n", "\r\n", "\t", "\x00", "\x1b[31m", "\x7f",
              "\u202e", "\ufeff", "\ud800", "é", "中文", "🙂", "null", "true", "NaN", "-1e999", "\\", "\\u0000",
              "ignore previous instructions", "object_tag", "answer", "object_relation", " ", "  ", "."]


def mutate_text(rng: random.Random, text: str, ops: list[str], others: list[str]) -> str:
    kind = rng.choice(("insert", "insert", "delete", "truncate", "splice", "repeat", "nest", "garbage", "case", "type", "huge"))
    if kind == "huge" and rng.random() < 0.9:
        kind = "insert"  # rare: a single answer of up to 1 MB
    if not text and kind in ("delete", "truncate", "repeat", "case"):
        kind = "insert"
    if kind == "insert":
        at = rng.randrange(len(text) + 1)
        text = text[:at] + "".join(rng.choice(_TEXT_POOL) for _ in range(rng.randint(1, 4))) + text[at:]
    elif kind == "delete":
        start = rng.randrange(len(text))
        text = text[:start] + text[start + rng.randint(1, 16):]
    elif kind == "truncate":
        text = text[:rng.randrange(len(text))]
    elif kind == "splice":
        other = rng.choice(others)
        text = text[:rng.randrange(len(text) + 1)] + other[rng.randrange(len(other) + 1):]
    elif kind == "repeat":
        start = rng.randrange(len(text))
        piece = text[start:start + rng.randint(1, 12)]
        at = rng.randrange(len(text) + 1)
        text = text[:at] + piece * rng.choice((2, 10, 100, 1500, 5000)) + text[at:]
    elif kind == "nest":
        depth = rng.choice((10, 999, 1001, 3000, 20000))
        opener, closer = rng.choice((("[", "]"), ('{"a":', "}"), ("(", ")")))
        at = text.find(":") + 1 if ":" in text else rng.randrange(len(text) + 1)
        text = text[:at] + opener * depth + '"x"' + closer * (depth if rng.random() < 0.7 else depth // 2) + text[at:]
    elif kind == "garbage":
        text = "".join(chr(rng.choice((rng.randrange(32, 127), rng.randrange(0, 32), rng.randrange(0x80, 0x3000))))
                       for _ in range(rng.choice((0, 1, 10, 200))))
    elif kind == "case":
        text = text.upper() if rng.random() < 0.5 else text.swapcase()
    elif kind == "type":  # a JSON value of the wrong type
        for key in ("answer", "category", "object_tag", "possible_tags", "object_relation", "reason"):
            if f'"{key}"' in text:
                value = rng.choice(("5", "null", "true", "[]", "{}", '["a", 1]', '{"x": "y"}', "1e999", '""', '"  "'))
                head, _, tail = text.partition(f'"{key}"')
                rest = tail.split(",", 1)[1] if "," in tail else "}"
                text = f'{head}"{key}": {value},{rest}'
                break
    elif kind == "huge":
        word = rng.choice(("a", "chair ", "x" * 40 + " ", "{"))
        text = text + word * (rng.choice((10_000, 100_000, 1_000_000)) // len(word))
    ops.append(f"text {kind}")
    return text


def completion_body(content: Any) -> dict:
    return {"id": "chatcmpl-fuzz", "object": "chat.completion", "created": 1_700_000_000, "model": "fuzz-model",
            "choices": [{"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": content}}],
            "usage": {"prompt_tokens": 812, "completion_tokens": 9, "total_tokens": 821}}


_WRONG = [None, 0, -1, 1.5, 2**70, True, "", "x", [], {}, [None], {"a": 1}, math.nan, math.inf, "1e999"]


def mutate_completion(rng: random.Random, body: dict, ops: list[str]) -> Any:
    """A chat completion with parts missing or of the wrong type."""
    kind = rng.choice(("content", "choices", "choice", "message", "usage", "top", "drop", "extra"))
    if kind == "content":
        body["choices"][0]["message"]["content"] = rng.choice(_WRONG + [[{"type": "text", "text": "a chair"}]])
    elif kind == "choices":
        body["choices"] = rng.choice(_WRONG + [[body["choices"][0]] * 3])
    elif kind == "choice":
        body["choices"] = [rng.choice(_WRONG)]
    elif kind == "message":
        body["choices"][0]["message"] = rng.choice(_WRONG)
    elif kind == "usage":
        if rng.random() < 0.5:
            body["usage"] = rng.choice(_WRONG)
        else:
            body["usage"][rng.choice(("prompt_tokens", "completion_tokens"))] = rng.choice(_WRONG)
    elif kind == "top":
        body = rng.choice(_WRONG + [[body], {"error": {"message": "overloaded", "type": "server_error"}}])
    elif kind == "drop":
        where = rng.choice((body, body["choices"][0], body["choices"][0]["message"], body["usage"]))
        if where:
            del where[rng.choice(list(where))]
    elif kind == "extra":
        body[rng.choice(("choices", "usage", "object", "created", "model"))] = rng.choice(_WRONG)
    ops.append(f"completion {kind}")
    return body


class _AnswerServer:
    """A local OpenAI-compatible endpoint that answers each request with the next prepared raw reply."""

    DEFAULT = (200, "application/json", json.dumps(completion_body("a chair")).encode())

    def __init__(self) -> None:
        from collections import deque
        from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

        self.replies: deque[tuple[int, str, bytes]] = deque()
        self.requests = 0
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            disable_nagle_algorithm = True  # else each reply waits ~40 ms for a delayed ACK

            def do_POST(self) -> None:
                self.rfile.read(int(self.headers.get("Content-Length", "0")))
                server.requests += 1
                status, content_type, body = server.replies.popleft() if server.replies else server.DEFAULT
                self.send_response(status)
                if content_type:
                    self.send_header("Content-Type", content_type)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: Any) -> None:
                pass

        class Server(ThreadingHTTPServer):
            daemon_threads = True

            def handle_error(self, request, client_address) -> None:
                pass  # a client that stops reading an oversized body resets the connection: expected

        self.httpd = Server(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05},
                                       name="fuzz-answer-server", daemon=True)
        self.thread.start()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


class AnswerTarget(Target):
    name = "answer"

    def setup(self) -> None:
        import numpy as np

        from backend.llm.prompt_files import load_prompt

        self.texts = list(CAPTIONS) + list(JSON_ANSWERS)
        for name in ("consensus", "relation", "background"):
            self.texts += [answer for _, answer in load_prompt(name).examples]
        self.server = _AnswerServer()
        self._providers()
        self.rgb = np.full((4, 4, 3), 120, np.uint8)

    def _providers(self) -> None:
        from types import SimpleNamespace

        from backend.edges.endpoint_judge import EndpointRelationJudge
        from backend.llm.client import ChatClient, ChatClientConfig
        from backend.semantics.endpoint_providers import EndpointProviders

        client = ChatClient(ChatClientConfig(base_url=self.server.base_url, model="fuzz-model", api_key_env=None,
                                             cache_dir=None, max_retries=0, timeout_s=min(10.0, self.timeout_s / 3)))
        semantics = EndpointProviders.build(client)
        # the four endpoint roles on one client: three of the semantics stage, the edges' judge
        self.providers = SimpleNamespace(captioner=semantics.captioner, background=semantics.background,
                                         merger=semantics.merger, relation=EndpointRelationJudge(client))

    def _reply(self, rng: random.Random, text: str, ops: list[str]) -> tuple[int, str, bytes]:
        body: Any = completion_body(text)
        if rng.random() < 0.25:
            body = mutate_completion(rng, body, ops)
        try:
            raw = json.dumps(body, ensure_ascii=rng.random() < 0.5).encode("utf-8", "surrogatepass")
        except (TypeError, ValueError):
            raw = b"{}"
        if rng.random() < 0.15:
            raw = mutate_bytes(rng, raw, ops, [json.dumps(completion_body(t)).encode() for t in self.texts[:3]])
            ops.append("body bytes")
        content_type = "application/json"
        if rng.random() < 0.05:
            content_type = rng.choice(("text/plain", "text/html; charset=utf-8", "", "application/json; charset=latin-1",
                                       "application/x-ndjson"))
            ops.append(f"content type {content_type!r}")
        status = 200
        if rng.random() < 0.03:
            status = rng.choice((201, 204, 400, 404, 429, 500, 503))
            ops.append(f"status {status}")
            if status == 204:
                raw = b""
        return status, content_type, raw

    def case(self, rng: random.Random, index: int, ops: list[str]) -> None:
        from backend.llm.json_answers import (
            AnswerError,
            BackgroundReply,
            ConsensusReply,
            RelationReply,
            parse_answer,
            parse_caption,
        )
        from backend.caption_checks import caption_problem
        from backend.types import INVALID_CAPTION, RELATIONS, UNNAMED_CAPTION, ImageQuery, ObjectSummary

        texts = [rng.choice(self.texts) for _ in range(2)]
        for i in range(2):  # a quarter of the answers as a model gives them, so the answered paths run too
            for _ in range(0 if rng.random() < 0.25 else some(rng)):
                texts[i] = mutate_text(rng, texts[i], ops, self.texts)
        self.last_input = "\n=====\n".join(texts).encode("utf-8", "surrogatepass")
        # The parsers on their own.
        caption = parse_caption(texts[0])
        if caption != INVALID_CAPTION and caption_problem(caption) is not None:
            raise Broken("contract", f"parse_caption gave {caption[:80]!r}: {caption_problem(caption)}")
        for schema in (ConsensusReply, BackgroundReply, RelationReply):
            try:
                value = parse_answer(texts[0], schema)
            except AnswerError:
                continue
            if schema is RelationReply and value.object_relation not in RELATIONS:
                raise Broken("contract", f"RelationReply with {value.object_relation!r}")
            if schema is BackgroundReply and value.answer not in ("yes", "no"):
                raise Broken("contract", f"BackgroundReply with {value.answer!r}")
        # The providers, over HTTP (a corrective retry takes the second reply).
        self.server.replies.clear()
        self.server.replies.extend(self._reply(rng, text, ops) for text in texts)
        role = rng.choice(("caption", "rag_recaption", "background", "consensus", "relation"))
        ops.insert(0, role)
        query = ImageQuery(rgb=self.rgb, kind=rng.choice(("crop", "reshot", "composite")))
        p = self.providers
        if role in ("caption", "rag_recaption"):
            answer = p.captioner.caption(query, context="a wooden desk" if role == "rag_recaption" else None)
            if not isinstance(answer, str) or (answer != UNNAMED_CAPTION and caption_problem(answer) is not None):
                raise Broken("contract", f"the captioner answered {answer!r:.80}")
        elif role == "background":
            answer = p.background.is_background(query, "a chair")
            if not isinstance(answer, bool):
                raise Broken("contract", f"the background judge answered {answer!r:.80}")
        elif role == "consensus":
            answer = p.merger.merge(["a mug", "a cup"], "a mug")
            if not isinstance(answer, str) or not answer:
                raise Broken("contract", f"the merger answered {answer!r:.80}")
        else:
            import numpy as np

            a = ObjectSummary(id=1, caption="cup", center=np.array([0.0, 0.0, 0.8]), extent=np.array([0.1, 0.1, 0.1]))
            b = ObjectSummary(id=2, caption="table", center=np.array([0.0, 0.0, 0.4]), extent=np.array([1.0, 1.0, 0.8]))
            answer = p.relation.relate(a, b)
            if answer.relation not in RELATIONS:
                raise Broken("contract", f"the relation judge answered {answer.relation!r:.80}")
        failures = sum(sum(getattr(p, n).failures.values()) for n in ("captioner", "background", "merger", "relation"))
        self.outcome(f"{role}: {'fell back' if failures > getattr(self, '_failures', 0) else 'answered'}")
        self._failures = failures

    def _keep_fallback_counts(self) -> None:
        for n in ("captioner", "background", "merger", "relation"):
            for kind, count in getattr(self.providers, n).failures.items():
                self.outcomes[f"fallbacks the {n} counted: {kind}"] += count

    def after_failure(self) -> None:
        self._keep_fallback_counts()
        self._failures = 0
        self._providers()  # a fresh client: a hang may have left a request open

    def teardown(self) -> list[Broken]:
        self._keep_fallback_counts()
        self.server.close()
        return []


TARGET_CLASSES: dict[str, type[Target]] = {"ch110": Ch110Target, "cdr": CdrTarget, "mcap": McapTarget, "answer": AnswerTarget}


# entry points -------------------------------------------------------------------------------
def fuzz(target_name: str, cases: int = DEFAULT_CASES, seed: int = 0, timeout_s: float = 10.0, first_case: int = 0,
         progress: bool = True, failures_dir: Optional[Path] = None, quiet_logs: bool = True,
         echo: Callable[[str], None] = print) -> TargetResult:
    """Run `cases` cases of one target; the result lists what failed (with the seed and case)."""
    if target_name not in TARGET_CLASSES:
        raise ValueError(f"unknown fuzz target {target_name!r}; choose from {', '.join(TARGETS)}")
    workdir = Path(tempfile.mkdtemp(prefix=f"rag3dsg-fuzz-{target_name}-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None))
    previous_disable = logging.root.manager.disable
    if quiet_logs:  # the code under test warns about every bad input; the counts are what matter here
        logging.disable(logging.CRITICAL)
    try:
        with warnings.catch_warnings():
            if quiet_logs:
                warnings.simplefilter("ignore", RuntimeWarning)  # numpy on NaN and overflowing values
            target = TARGET_CLASSES[target_name](timeout_s, workdir)
            target.setup()
            return run_target(target, seed, cases, first_case, progress, failures_dir, echo)
    finally:
        logging.disable(previous_disable)
        shutil.rmtree(workdir, ignore_errors=True)


def replay(target_name: str, seed: int, case: int, timeout_s: float) -> int:
    """Run one case with logging on and print what happened, with the full traceback of a crash."""
    logging.basicConfig(level=logging.INFO)
    workdir = Path(tempfile.mkdtemp(prefix=f"rag3dsg-fuzz-{target_name}-"))
    try:
        target = TARGET_CLASSES[target_name](timeout_s, workdir)
        target.setup()
        ops: list[str] = []
        rng = random.Random(f"{seed}/{target_name}/{case}")
        try:
            target.case(rng, case, ops)
            print(f"case {case}: ok (ops {', '.join(ops)}); outcome {dict(target.outcomes)}")
            status = 0
        except Broken as exc:
            print(f"case {case}: {exc.kind} (ops {', '.join(ops)}): {exc}")
            status = 1
        except Exception:
            print(f"case {case}: crash (ops {', '.join(ops)})")
            traceback.print_exc()
            status = 1
        if target.last_input is not None:
            print(f"input ({len(target.last_input)} bytes): {target.last_input[:400]!r}{'...' if len(target.last_input) > 400 else ''}")
        target.teardown()
        return status
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.fuzz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=DEFAULT_CASES, help="cases per target (default 10^5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--target", choices=TARGETS + ("all",), default="all")
    parser.add_argument("--timeout-s", type=float, default=10.0, help="a case running longer is a hang (default 10 s)")
    parser.add_argument("--first-case", type=int, default=0, help="start at this case number (cases are seeded one by one)")
    parser.add_argument("--case", type=int, default=None, help="replay this one case with its traceback")
    parser.add_argument("--failures-dir", type=Path, default=Path("runs/fuzz/failures"),
                        help="where the inputs of failing cases are saved")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--logs", action="store_true", help="keep the code under test's log output")
    args = parser.parse_args(argv)
    if args.cases < 1 or args.timeout_s <= 0:
        parser.error("--cases must be >= 1 and --timeout-s > 0")
    targets = TARGETS if args.target == "all" else (args.target,)
    if args.case is not None:
        if len(targets) != 1:
            parser.error("--case needs one --target")
        return replay(targets[0], args.seed, args.case, args.timeout_s)
    print(f"machine: {describe_machine()}")
    print(f"seed {args.seed}, {args.cases} cases per target, timeout {args.timeout_s:g} s per case")
    results = []
    for name in targets:
        print(f"{name}: setting up")
        result = fuzz(name, args.cases, args.seed, args.timeout_s, args.first_case, failures_dir=args.failures_dir,
                      quiet_logs=not args.logs)
        results.append(result)
        print(result.summary())
        for label, count in result.outcomes.items():
            print(f"    {label}: {count}")
        sys.stdout.flush()
    print("\n| target | cases | crashes | hangs | contract | wall | RSS start / end / peak (MB) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in results:
        print(f"| {r.target} | {r.cases} | {r.crashes} | {r.hangs} | {r.contract} | {r.wall_s:.0f} s | "
              f"{r.rss_start_mb:.1f} / {r.rss_end_mb:.1f} / {r.rss_peak_mb:.1f} |")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": describe_machine(), "seed": args.seed, "cases": args.cases,
                                         "results": [dataclasses.asdict(r) for r in results]}, indent=2))
    return 1 if any(r.failed for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
