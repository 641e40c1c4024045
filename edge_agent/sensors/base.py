"""What every sensor source produces, and the interface every source implements.

A source (real driver, file playback or simulation) runs its own reader thread and hands
each sample to a callback; it never blocks on the consumer. Three clocks appear on every
sample, all integer nanoseconds:

- `device_stamp_ns`: what the device itself reported, on its own clock (the CH110's
  millisecond counter, the MID-360's clock under FAST-LIO2, the D435's hardware clock);
- `host_receive_ns`: the host's wall clock (CLOCK_REALTIME) when the sample reached us;
- `stamp_ns`: the capture time on the host's wall clock, the one time base every recorded
  message uses. A source fills it when it knows it (the D435 with global time enabled maps
  its clock to the host's); otherwise it is None and `edge_agent.sync` estimates it from
  the other two.

The SCOUT MINI chassis (edge_agent/sensors/scout_mini.py) builds its ROS messages itself
(/chassis/odom, /chassis/battery, /chassis/diagnostics, /cmd_vel) and hands them over as
`TopicMessage`s, which the pipeline records as they are.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Union

import numpy as np

from shared.camera import CameraIntrinsics
from shared.errors import UserError
from shared.se3 import Pose
from shared.topics import Topic


class DeviceUnavailable(UserError):
    """A device the run needs is not there (or cannot be opened): the message names it and what to check."""


@dataclass
class ColorFrame:
    """One colour image, RGB."""

    device_stamp_ns: int
    host_receive_ns: int
    stamp_ns: Optional[int]
    frame_number: int
    """The device's frame counter (gaps mean the device dropped frames)."""
    rgb: np.ndarray
    """H x W x 3 uint8, RGB order."""
    intrinsics: CameraIntrinsics


@dataclass
class DepthFrame:
    """One depth image aligned to the colour camera."""

    device_stamp_ns: int
    host_receive_ns: int
    stamp_ns: Optional[int]
    frame_number: int
    depth_mm: np.ndarray
    """H x W uint16 millimetres, 0 = no depth; same size and intrinsics as the colour image."""


@dataclass
class ImuSample:
    """One IMU reading in SI units, in the IMU's frame."""

    device_stamp_ns: int
    host_receive_ns: int
    stamp_ns: Optional[int]
    linear_acceleration: np.ndarray
    """Specific force, m/s^2 (at rest and level: about +9.81 on z)."""
    angular_velocity: np.ndarray
    """rad/s."""
    orientation_xyzw: Optional[np.ndarray] = None
    """The IMU's own attitude estimate, quaternion x, y, z, w, if it reports one."""
    magnetic_field_ut: Optional[np.ndarray] = None
    """Magnetometer, microtesla, if present."""


@dataclass
class OdometrySample:
    """One odometry state: the pose of `child_frame_id` in `frame_id` (FAST-LIO2: body in camera_init)."""

    device_stamp_ns: int
    host_receive_ns: int
    stamp_ns: Optional[int]
    pose: Pose
    linear_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Velocity of the child frame, m/s, expressed in the child frame."""
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Angular velocity of the child frame, rad/s, expressed in the child frame."""
    frame_id: str = "camera_init"
    child_frame_id: str = "body"


@dataclass
class TopicMessage:
    """A message a source has built itself, recorded as it is on `topic` (the chassis' topics)."""

    host_receive_ns: int
    stamp_ns: int
    """Its header stamp, on the host's wall clock."""
    topic: Topic
    message: Any
    """A rosbags message of topic.msgtype (shared/messages.py builders)."""


Sample = Union[ColorFrame, DepthFrame, ImuSample, OdometrySample, TopicMessage]
SampleCallback = Callable[[Sample], None]


@dataclass
class SourceStats:
    """Counters a source keeps; the health monitor reads them."""

    samples: int = 0
    """Samples delivered to the callback."""
    errors: int = 0
    """Recoverable errors (corrupt packets, decode failures)."""
    reconnects: int = 0
    """Times the source lost its device and got it back."""
    connected: bool = False
    last_error: str = ""


class SensorSource(ABC):
    """A running producer of samples: `start(callback)`, then `stop()`.

    Implementations read in their own thread and call `callback` for every sample; the
    callback must return quickly (it only enqueues). `stop()` is idempotent and returns once
    the reader thread has ended.
    """

    name: str = "sensor"

    def __init__(self) -> None:
        self.stats = SourceStats()
        self._stop = threading.Event()

    def require_present(self) -> None:
        """Raise DeviceUnavailable when the device this source reads is not there. The agent asks
        every source before it creates the capture, so a missing device leaves no files behind."""

    @abstractmethod
    def start(self, callback: SampleCallback) -> None: ...

    @abstractmethod
    def stop(self) -> None: ...

    @property
    def finished(self) -> bool:
        """True when a finite source (playback, simulation) has delivered everything."""
        return False

    def health_report(self) -> Optional[tuple[dict[str, str], int]]:
        """(values, DiagnosticLevel) for /agent/health under the source's name, from a source with more
        to say than its stream's rate (the base: link, battery, errors, command source); None otherwise.
        values["message"] is the one-line summary."""
        return None

    def frame_companions(self, frame: ColorFrame, stamp_ns: int) -> list[tuple[Topic, Any]]:
        """Messages this source records beside a colour frame it produced, stamped `stamp_ns` (the
        frame's capture stamp on the host clock): (topic, message) pairs. None for a real device;
        the synthetic world's camera hands over its ground truth this way, beside the frame."""
        return []
