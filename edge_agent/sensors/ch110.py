"""The HiPNUC CH110's binary serial protocol: frames, the 0x91 IMU packet, a streaming parser.

A frame on the wire (all little-endian):

    offset 0  2 bytes  sync 0x5A 0xA5
    offset 2  uint16   payload length N
    offset 4  uint16   CRC-16/XMODEM (poly 0x1021, init 0) over bytes 0..3 and the payload
    offset 6  N bytes  payload: one or more packets, each starting with a tag byte

The IMU packet (tag 0x91, 76 bytes) carries a millisecond stamp, acceleration in g, angular
rate in deg/s, the magnetic field in uT, Euler angles in degrees and the attitude quaternion
in w, x, y, z order; a frame holding one is 82 bytes. Layout, CRC and the 506-byte payload
limit follow HiPNUC's public decoder (github.com/hipnuc/products, c/hipnuc/hipnuc_dec.h).

`Ch110Parser` takes whatever a serial read returned and yields packets. It never raises on
bad input: it counts CRC failures, implausible lengths and skipped bytes, steps one byte past
a bad frame start and resynchronises on the next 0x5A 0xA5, so a corrupted byte costs exactly
the frame it hit. `to_imu_sample` converts a packet to SI units for the rest of the agent.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass

import numpy as np

from edge_agent.sensors.base import ImuSample
from shared.se3 import quat_wxyz_to_xyzw

SYNC = b"\x5a\xa5"
HEADER_SIZE = 6
"""Sync (2) + length (2) + CRC (2)."""
MAX_PAYLOAD_SIZE = 506
"""Largest payload HiPNUC's decoder accepts; a longer announced length means a false sync."""
HI91_TAG = 0x91
HI91_SIZE = 76
HI91_FRAME_SIZE = HEADER_SIZE + HI91_SIZE
BITS_PER_SERIAL_BYTE = 10
"""8N1 framing: start bit, 8 data bits, stop bit."""
WIRE_G_MPS2 = 9.8
"""m/s^2 per g in the 0x91 packet: HiPNUC's SDK states the firmware divides m/s^2 by 9.8
(hipnuc_sample.h: "1 G on the wire = 9.8 m/s^2"), not by standard gravity 9.80665."""
MS_COUNTER_WRAP = 2**32

# tag u8, main_status u16, temperature i8, pressure f32, system time u32,
# acc[3], gyr[3], mag[3], roll/pitch/yaw, quat w x y z: all f32.
_HI91 = struct.Struct("<BHbfI3f3f3f3f4f")
assert _HI91.size == HI91_SIZE
_HEADER = struct.Struct("<2sHH")


def max_frame_rate_hz(baud: int, frame_size: int = HI91_FRAME_SIZE) -> float:
    """The most frames per second a UART at `baud` can carry (115200 baud: about 140 Hz of 0x91)."""
    if baud <= 0:
        raise ValueError(f"baud must be positive, got {baud}")
    return baud / (BITS_PER_SERIAL_BYTE * frame_size)


def frame_crc(header4: bytes, payload: bytes) -> int:
    """CRC-16/XMODEM over the first four header bytes, then the payload."""
    return binascii.crc_hqx(payload, binascii.crc_hqx(header4, 0))


def _vector(owner: str, name: str, value: object, size: int) -> tuple[float, ...]:
    try:
        items = tuple(float(v) for v in value)  # type: ignore[union-attr]
    except TypeError:
        raise ValueError(f"{owner}.{name} must be a sequence of {size} numbers, got {value!r}") from None
    if len(items) != size:
        raise ValueError(f"{owner}.{name} must have {size} elements, got {len(items)}: {value!r}")
    return items


@dataclass(frozen=True)
class Ch110Packet:
    """One 0x91 IMU packet in the units the CH110 sends (the wire's float32 values, widened)."""

    main_status: int
    """Status bits (uint16); HiPNUC documents e.g. attitude/gyro-bias not yet converged, magnetic disturbance."""
    temperature_c: int
    """Sensor temperature, whole degrees Celsius (int8)."""
    air_pressure_pa: float
    """Air pressure, Pa (0 on models without a barometer)."""
    system_time_ms: int
    """The device's millisecond counter (uint32; uptime on a CH110 without time sync; wraps after ~49.7 days)."""
    acc_g: tuple[float, float, float]
    """Specific force in g (see WIRE_G_MPS2), IMU frame."""
    gyr_dps: tuple[float, float, float]
    """Angular rate, degrees per second, IMU frame."""
    mag_ut: tuple[float, float, float]
    """Magnetic field, microtesla, IMU frame."""
    euler_deg: tuple[float, float, float]
    """Roll, pitch, yaw in degrees, in the device's configured Euler convention."""
    quat_wxyz: tuple[float, float, float, float]
    """Attitude quaternion w, x, y, z (body to the device's navigation frame)."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name, low, high in (("main_status", 0, 0xFFFF), ("temperature_c", -128, 127),
                                ("system_time_ms", 0, MS_COUNTER_WRAP - 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
                raise ValueError(f"{owner}.{name} must be an integer in [{low}, {high}], got {value!r}")
            object.__setattr__(self, name, int(value))
        object.__setattr__(self, "air_pressure_pa", float(self.air_pressure_pa))
        for name, size in (("acc_g", 3), ("gyr_dps", 3), ("mag_ut", 3), ("euler_deg", 3), ("quat_wxyz", 4)):
            object.__setattr__(self, name, _vector(owner, name, getattr(self, name), size))


def encode_payload(packet: Ch110Packet) -> bytes:
    """The 76-byte 0x91 payload (floats rounded to float32, as the device sends them)."""
    return _HI91.pack(HI91_TAG, packet.main_status, packet.temperature_c, packet.air_pressure_pa,
                      packet.system_time_ms, *packet.acc_g, *packet.gyr_dps, *packet.mag_ut,
                      *packet.euler_deg, *packet.quat_wxyz)


def encode_frame(packet: Ch110Packet) -> bytes:
    """A complete 82-byte frame, as a CH110 would send it (tests and the simulated device)."""
    payload = encode_payload(packet)
    header4 = SYNC + struct.pack("<H", len(payload))
    return header4 + struct.pack("<H", frame_crc(header4, payload)) + payload


def decode_payload(payload: bytes) -> Ch110Packet:
    """One 0x91 packet from exactly its 76 payload bytes; ValueError names what is wrong."""
    payload = bytes(payload)
    if len(payload) != HI91_SIZE:
        raise ValueError(f"a 0x91 payload is {HI91_SIZE} bytes, got {len(payload)}")
    if payload[0] != HI91_TAG:
        raise ValueError(f"expected packet tag 0x91, got 0x{payload[0]:02X}")
    return _unpack_hi91(payload, 0)


def _unpack_hi91(buffer: bytes | bytearray | memoryview, offset: int) -> Ch110Packet:
    v = _HI91.unpack_from(buffer, offset)
    return Ch110Packet(main_status=v[1], temperature_c=v[2], air_pressure_pa=v[3], system_time_ms=v[4],
                       acc_g=v[5:8], gyr_dps=v[8:11], mag_ut=v[11:14], euler_deg=v[14:17], quat_wxyz=v[17:21])


@dataclass
class Ch110ParserStats:
    """What a parser has seen: bytes_fed = bytes_in_frames + bytes_skipped + the parser's pending bytes."""

    frames_ok: int = 0
    """Frames whose CRC matched."""
    packets: int = 0
    """0x91 packets decoded."""
    crc_errors: int = 0
    """Candidate frames whose CRC did not match (a corrupted frame, or a false sync)."""
    length_errors: int = 0
    """Candidate frames announcing a length of 0 or above the limit, or a 0x91 cut short inside a payload."""
    unknown_tags: int = 0
    """Packets with a tag other than 0x91 (the rest of that payload is skipped: its layout is unknown)."""
    bytes_skipped: int = 0
    """Bytes not part of any valid frame (garbage, corrupted frames)."""
    bytes_in_frames: int = 0
    """Bytes of frames whose CRC matched, headers included."""
    bytes_fed: int = 0
    """All bytes given to feed()."""


class Ch110Parser:
    """Streaming decoder: feed() any chunks, get back the complete packets, in order."""

    def __init__(self, max_payload_size: int = MAX_PAYLOAD_SIZE) -> None:
        if not 1 <= max_payload_size <= 0xFFFF:
            raise ValueError(f"max_payload_size must be in [1, 65535], got {max_payload_size}")
        self.max_payload_size = max_payload_size
        self.stats = Ch110ParserStats()
        self._buffer = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held back: the start of a frame not yet complete (or a trailing 0x5A)."""
        return len(self._buffer)

    def reset(self) -> None:
        """Forget any partial frame (after a reconnect its rest never comes); counts it as skipped."""
        self.stats.bytes_skipped += len(self._buffer)
        self._buffer.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Ch110Packet]:
        stats = self.stats
        stats.bytes_fed += len(data)
        buf = self._buffer
        buf += data
        size = len(buf)
        packets: list[Ch110Packet] = []
        pos = 0
        while True:
            start = buf.find(SYNC, pos)
            if start < 0:
                # A final 0x5A may be the first half of the next sync word.
                keep = 1 if size > pos and buf[size - 1] == SYNC[0] else 0
                stats.bytes_skipped += size - keep - pos
                pos = size - keep
                break
            stats.bytes_skipped += start - pos
            pos = start
            if size - pos < HEADER_SIZE:
                break
            _, length, crc = _HEADER.unpack_from(buf, pos)
            if length == 0 or length > self.max_payload_size:
                stats.length_errors += 1
                stats.bytes_skipped += 1
                pos += 1
                continue
            end = pos + HEADER_SIZE + length
            if end > size:
                break
            payload = memoryview(buf)[pos + HEADER_SIZE:end]
            try:
                if binascii.crc_hqx(payload, binascii.crc_hqx(buf[pos:pos + 4], 0)) != crc:
                    # Step one byte only: a real frame may start inside this false or damaged one.
                    stats.crc_errors += 1
                    stats.bytes_skipped += 1
                    pos += 1
                    continue
                stats.frames_ok += 1
                stats.bytes_in_frames += end - pos
                self._decode_packets(payload, packets)
            finally:
                payload.release()  # a live view would forbid resizing the buffer
            pos = end
        del buf[:pos]
        return packets

    def _decode_packets(self, payload: memoryview, out: list[Ch110Packet]) -> None:
        offset, size = 0, len(payload)
        while offset < size:
            tag = payload[offset]
            if tag != HI91_TAG:
                self.stats.unknown_tags += 1
                return
            if size - offset < HI91_SIZE:
                self.stats.length_errors += 1
                return
            out.append(_unpack_hi91(payload, offset))
            self.stats.packets += 1
            offset += HI91_SIZE


@dataclass
class MsCounterUnwrapper:
    """Turns the CH110's uint32 millisecond counter into a non-wrapping nanosecond device stamp.

    A step back by more than half the counter range is the wrap (every ~49.7 days); any other
    step back means the device restarted (it is powered over USB, so an unplug usually resets
    it): the count starts again from the new value and `resets` says so, for the sync stage.
    """

    wraps: int = 0
    """Times the counter has wrapped since the last reset."""
    resets: int = 0
    """Backward jumps that are not a wrap: device restarts (the device clock began again)."""
    last_ms: int | None = None
    """The last raw counter value seen."""

    def unwrap_ns(self, system_time_ms: int) -> int:
        ms = int(system_time_ms)
        if not 0 <= ms < MS_COUNTER_WRAP:
            raise ValueError(f"system_time_ms must be a uint32, got {system_time_ms!r}")
        if self.last_ms is not None and ms < self.last_ms:
            if self.last_ms - ms > MS_COUNTER_WRAP // 2:
                self.wraps += 1
            else:
                self.resets += 1
                self.wraps = 0
        self.last_ms = ms
        return (self.wraps * MS_COUNTER_WRAP + ms) * 1_000_000


QUATERNION_NORM_TOLERANCE = 1e-3
"""How far from 1 a packet's quaternion norm may be. The wire's float32 components leave it within
about 1e-7 of 1; a zero or scaled quaternion is a damaged sample, not rounding."""


def packet_problem(packet: Ch110Packet) -> str | None:
    """Why the packet cannot become an IMU sample (a CRC-valid frame may still carry a NaN or a zero
    quaternion), or None when it can."""
    for name in ("acc_g", "gyr_dps", "mag_ut", "quat_wxyz"):
        if not all(math.isfinite(v) for v in getattr(packet, name)):
            return f"non-finite {name}"
    norm = math.sqrt(sum(v * v for v in packet.quat_wxyz))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return "orientation not a unit quaternion"
    return None


def to_imu_sample(packet: Ch110Packet, host_receive_ns: int, unwrapper: MsCounterUnwrapper,
                  g_mps2: float = WIRE_G_MPS2) -> ImuSample:
    """SI units: g -> m/s^2 (times g_mps2), deg/s -> rad/s, quaternion w,x,y,z -> x,y,z,w (normalised:
    float32 rounding leaves it up to ~1e-7 off unit length). Check `packet_problem` first; a packet
    it rejects raises ValueError here.

    `stamp_ns` stays None: the device clock is aligned to the host's by the sync stage.
    """
    if not (math.isfinite(g_mps2) and g_mps2 > 0):
        raise ValueError(f"g_mps2 must be positive and finite, got {g_mps2}")
    problem = packet_problem(packet)
    if problem is not None:
        raise ValueError(f"CH110 packet at device time {packet.system_time_ms} ms: {problem}")
    quat = np.asarray(packet.quat_wxyz, dtype=float)
    return ImuSample(
        device_stamp_ns=unwrapper.unwrap_ns(packet.system_time_ms),
        host_receive_ns=int(host_receive_ns),
        stamp_ns=None,
        linear_acceleration=np.asarray(packet.acc_g, dtype=float) * g_mps2,
        angular_velocity=np.radians(np.asarray(packet.gyr_dps, dtype=float)),
        orientation_xyzw=quat_wxyz_to_xyzw(quat / np.linalg.norm(quat)),
        magnetic_field_ut=np.asarray(packet.mag_ut, dtype=float),
    )

