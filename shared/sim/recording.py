"""The on-disk form of a simulated run: what `rag3dsg sim` writes and the edge agent's
simulated sensors replay.

A run directory holds::

    world.json            ground truth: objects, relations, occlusions, patrol loop (shared.sim.world)
    sim_config.yaml       the resolved SimConfig that produced the run
    calibration.json      camera intrinsics, extrinsics (base_link -> sensors), T_map_odom
    manifest.json         format version, stream counts, sha256 of every other file
    camera/frames.csv     one row per frame: index, t_true_ns, color_stamp_ns, depth_stamp_ns, host_receive_ns
    camera/color/NNNNNN.png     8-bit colour, stored so that any image viewer shows it right
    camera/depth/NNNNNN.png     16-bit depth in millimetres, 0 = invalid (D435 noise model applied)
    camera/instance/NNNNNN.png  16-bit ground-truth instance ids (world.json object ids), 0 = none
    imu.csv               t_true_ns, device_stamp_ns, host_receive_ns, specific force (m/s^2, IMU frame),
                          angular rate (rad/s), magnetometer (uT), AHRS orientation (x, y, z, w)
    lio.csv               t_true_ns, device_stamp_ns, host_receive_ns, body (IMU) pose in camera_init
                          (x, y, z, qx, qy, qz, qw), body-frame linear (m/s) and angular (rad/s) velocity
    ground_truth/camera_poses.csv   index, t_true_ns, T_map_camera_optical (x, y, z, qx, qy, qz, qw)
    ground_truth/base_poses.csv     t_ns, T_map_base (x, y, z, qx, qy, qz, qw) at 100 Hz

Times: `t_true_ns` is the simulation's true time; `*_stamp_ns` are what each device's own clock
reports (offset, drift, jitter); `host_receive_ns` is when the host would have received it. All
integers in nanoseconds. CSV files have a header row; floats are written with 9 significant
digits (10 for positions), so the same run gives the same bytes.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from shared.camera import CameraIntrinsics
from shared.frames import Extrinsics, MountPose
from shared.se3 import Pose
from shared.sim.world import World
from shared.errors import InputError

RECORDING_FORMAT_VERSION = 1

FRAMES_COLUMNS = ("index", "t_true_ns", "color_stamp_ns", "depth_stamp_ns", "host_receive_ns")
IMU_COLUMNS = (
    "t_true_ns", "device_stamp_ns", "host_receive_ns",
    "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz", "qx", "qy", "qz", "qw",
)  # fmt: skip
LIO_COLUMNS = (
    "t_true_ns", "device_stamp_ns", "host_receive_ns",
    "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz",
)  # fmt: skip
POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")

STREAM_TIME_COLUMNS = 3
"""Every sensor stream table starts with three integer time columns."""


@dataclass
class Calibration:
    """Everything a consumer needs to interpret the streams geometrically."""

    intrinsics: CameraIntrinsics
    extrinsics: Extrinsics
    T_map_odom: Pose
    """Where FAST-LIO2's camera_init (= odom) frame sits in the map frame."""

    def to_dict(self) -> dict:
        return {
            "intrinsics": asdict(self.intrinsics),
            "extrinsics": asdict(self.extrinsics),
            "T_map_odom": {"xyz": self.T_map_odom.translation.tolist(), "q_xyzw": self.T_map_odom.quat_xyzw().tolist()},
        }

    @classmethod
    def from_dict(cls, data: dict) -> Calibration:
        ext = data["extrinsics"]
        return cls(
            intrinsics=CameraIntrinsics(**data["intrinsics"]),
            extrinsics=Extrinsics(**{k: MountPose(**v) for k, v in ext.items()}),
            T_map_odom=Pose.from_xyzw(data["T_map_odom"]["xyz"], data["T_map_odom"]["q_xyzw"]),
        )


@dataclass
class FrameRecord:
    """One camera frame as listed in camera/frames.csv, with paths to its images."""

    index: int
    t_true_ns: int
    color_stamp_ns: int
    depth_stamp_ns: int
    host_receive_ns: int
    color_path: Path
    depth_path: Path
    instance_path: Path

    def load_color(self) -> np.ndarray:
        """H x W x 3 uint8, RGB."""
        import cv2

        bgr = _imread(self.color_path, cv2.IMREAD_COLOR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def load_depth_mm(self) -> np.ndarray:
        """H x W uint16 millimetres, 0 = invalid."""
        import cv2

        return _imread(self.depth_path, cv2.IMREAD_UNCHANGED, expect_dtype=np.uint16)

    def load_instance(self) -> np.ndarray:
        """H x W uint16 object ids, 0 = none."""
        import cv2

        return _imread(self.instance_path, cv2.IMREAD_UNCHANGED, expect_dtype=np.uint16)


def _imread(path: Path, flags: int, expect_dtype=None) -> np.ndarray:
    import cv2

    image = cv2.imread(str(path), flags)
    if image is None:
        raise FileNotFoundError(f"cannot read image {path} (missing or not a PNG)")
    if expect_dtype is not None and image.dtype != expect_dtype:
        raise InputError(f"{path}: expected {np.dtype(expect_dtype).name} pixels, found {image.dtype}")
    return image


def frame_image_paths(root: Path, index: int) -> tuple[Path, Path, Path]:
    name = f"{index:06d}.png"
    return root / "camera" / "color" / name, root / "camera" / "depth" / name, root / "camera" / "instance" / name


def write_png(path: Path, image: np.ndarray, compression: int) -> None:
    """Write an RGB (converted to PNG's BGR order for OpenCV) or single-channel image."""
    import cv2

    data = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    if not cv2.imwrite(str(path), data, [cv2.IMWRITE_PNG_COMPRESSION, int(compression)]):
        raise OSError(f"could not write {path}")


def write_table(path: Path, columns: tuple[str, ...], int_part: np.ndarray, float_part: np.ndarray | None) -> None:
    """CSV with integer time columns first, then floats at fixed significant digits."""
    int_part = np.asarray(int_part, dtype=np.int64).reshape(len(int_part), -1)
    lines = [",".join(columns)]
    if float_part is None:
        for row in int_part:
            lines.append(",".join(str(int(x)) for x in row))
    else:
        float_part = np.asarray(float_part, dtype=float).reshape(len(float_part), -1)
        if len(float_part) != len(int_part):
            raise InputError(f"{path.name}: {len(int_part)} time rows but {len(float_part)} value rows")
        for ints, floats in zip(int_part, float_part):
            lines.append(",".join([*(str(int(x)) for x in ints), *(_fmt(x) for x in floats)]))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _fmt(x: float) -> str:
    text = f"{x:.10g}"
    return "0" if text == "-0" else text


def read_table(path: Path, expected_columns: tuple[str, ...], n_int: int) -> tuple[np.ndarray, np.ndarray]:
    """Read a table written by `write_table`: (N x n_int int64 columns, N x m float64 values)."""
    if not path.exists():
        raise FileNotFoundError(f"missing stream file {path}")
    with path.open(encoding="utf-8") as f:
        header = f.readline().strip().split(",")
    if tuple(header) != expected_columns:
        raise InputError(f"{path}: columns {header} do not match the expected {list(expected_columns)}")
    rows = np.loadtxt(path, delimiter=",", skiprows=1, dtype=str, ndmin=2)
    if rows.size == 0:
        return np.zeros((0, n_int), np.int64), np.zeros((0, len(expected_columns) - n_int))
    ints = rows[:, :n_int].astype(np.int64)
    floats = rows[:, n_int:].astype(np.float64)
    return ints, floats


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(root: Path, counts: dict[str, int]) -> Path:
    """manifest.json: format version, counts and the sha256 of every other file in the run."""
    files = sorted(p for p in root.rglob("*") if p.is_file() and p.name != "manifest.json")
    manifest = {
        "format": "rag3dsg-sim",
        "format_version": RECORDING_FORMAT_VERSION,
        "counts": counts,
        "sha256": {str(p.relative_to(root)): sha256_of(p) for p in files},
    }
    path = root / "manifest.json"
    path.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return path


class SimRecording:
    """Read access to a run directory written by `rag3dsg sim`."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        manifest_path = self.root / "manifest.json"
        if not manifest_path.exists():
            raise FileNotFoundError(
                f"{self.root} is not a simulated run (no manifest.json); create one with `rag3dsg sim --out {self.root}`"
            )
        self.manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
        version = self.manifest.get("format_version")
        if self.manifest.get("format") != "rag3dsg-sim" or version != RECORDING_FORMAT_VERSION:
            raise InputError(
                f"{manifest_path}: format {self.manifest.get('format')!r} v{version}; "
                f"this build reads rag3dsg-sim v{RECORDING_FORMAT_VERSION}"
            )
        self.world = World.load(self.root / "world.json")
        self.calibration = Calibration.from_dict(json.loads((self.root / "calibration.json").read_text(encoding="utf-8")))

    def verify(self) -> list[str]:
        """Files whose content no longer matches the manifest (empty when intact)."""
        bad = []
        for rel, digest in self.manifest["sha256"].items():
            path = self.root / rel
            if not path.exists() or sha256_of(path) != digest:
                bad.append(rel)
        return bad

    def frames(self) -> Iterator[FrameRecord]:
        ints, _ = read_table(self.root / "camera" / "frames.csv", FRAMES_COLUMNS, len(FRAMES_COLUMNS))
        for index, t_true, color_stamp, depth_stamp, host in ints:
            color, depth, instance = frame_image_paths(self.root, int(index))
            yield FrameRecord(int(index), int(t_true), int(color_stamp), int(depth_stamp), int(host), color, depth, instance)

    def imu(self) -> tuple[np.ndarray, np.ndarray]:
        """(N x 3 int64 times: t_true, device stamp, host receive; N x 13 floats as IMU_COLUMNS)."""
        return read_table(self.root / "imu.csv", IMU_COLUMNS, STREAM_TIME_COLUMNS)

    def lio(self) -> tuple[np.ndarray, np.ndarray]:
        """(N x 3 int64 times: t_true, device stamp, host receive; N x 13 floats as LIO_COLUMNS)."""
        return read_table(self.root / "lio.csv", LIO_COLUMNS, STREAM_TIME_COLUMNS)

    def base_poses(self) -> tuple[np.ndarray, list[Pose]]:
        """Ground-truth T_map_base at 100 Hz: (times in ns, poses)."""
        ints, floats = read_table(self.root / "ground_truth" / "base_poses.csv", ("t_ns", *POSE_COLUMNS), 1)
        return ints[:, 0], [Pose.from_xyzw(f[:3], f[3:7]) for f in floats]

    def camera_poses(self) -> dict[int, Pose]:
        """Ground-truth T_map_camera_optical per frame index."""
        ints, floats = read_table(self.root / "ground_truth" / "camera_poses.csv", ("index", "t_true_ns", *POSE_COLUMNS), 2)
        return {int(i): Pose.from_xyzw(f[:3], f[3:7]) for i, f in zip(ints[:, 0], floats)}
