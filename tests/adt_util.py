"""Loading the ADT kitchen frames (team_shared/data/adt-kitchen, see its README.md) as upright
PosedFrames, with their ground-truth instance images and categories, for tests."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from backend.ingest.posed_frame import PosedFrame
from shared.camera import CameraIntrinsics
from shared.se3 import Pose

ADT_FRAMES = ("000000", "000001", "000002")

# Rotating the image 90 degrees clockwise sends pixel (u, v) of the W x H original to (H-1-v, u),
# so the new camera axes are x' = -y, y' = x, z' = z: p_old = R_OLD_NEW @ p_new.
R_OLD_NEW = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


# The ADT world is y up (the fridge's and the kitchen island's boxes are tallest along world y:
# 1.53 m and 0.90 m); rag3dsg maps are z up (DetectorSegmenter takes "up" as the map's +z).
# T_MAP_WORLD turns the ADT world about x by +90 degrees: world +y becomes map +z.
T_MAP_WORLD = Pose.from_matrix(np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]]))


def adt_root(team_shared: Path) -> Path:
    return Path(team_shared) / "data" / "adt-kitchen"


def rotate_cw(image: np.ndarray) -> np.ndarray:
    """90 degrees clockwise, for any dtype (cv2.rotate refuses uint64): same as cv2.ROTATE_90_CLOCKWISE."""
    return np.ascontiguousarray(np.rot90(image, k=-1))


def rotate_intrinsics_cw(k: CameraIntrinsics) -> CameraIntrinsics:
    return CameraIntrinsics(width=k.height, height=k.width, fx=k.fy, fy=k.fx, cx=k.height - 1 - k.cy, cy=k.cx)


def rotate_pose_cw(T_map_camera: Pose) -> Pose:
    R = np.eye(4)
    R[:3, :3] = R_OLD_NEW
    return Pose.from_matrix(T_map_camera.matrix() @ R)


def load_raw(root: Path, name: str) -> tuple[PosedFrame, np.ndarray]:
    """The frame in the sensor's native (sideways) orientation, its pose in the z-up map frame
    (T_MAP_WORLD @ T_world_camera), and its uint64 instance image."""
    frames = root / "frames"
    bgr = cv2.imread(str(frames / f"{name}_rgb.png"), cv2.IMREAD_COLOR)
    depth_mm = cv2.imread(str(frames / f"{name}_depth.png"), cv2.IMREAD_UNCHANGED)
    instance = np.load(frames / f"{name}_instance.npy")
    K = np.loadtxt(root / "intrinsics.txt")
    h, w = depth_mm.shape
    intrinsics = CameraIntrinsics(width=w, height=h, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])
    pose = T_MAP_WORLD @ Pose.from_matrix(np.loadtxt(frames / f"{name}_pose.txt"))
    meta = {f["frame"]: f for f in json.loads((root / "annotations.json").read_text())["frames"]}[name]
    frame = PosedFrame(
        index=int(name),
        stamp_ns=int(meta["timestamp_ns"]),
        rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
        depth_m=depth_mm.astype(np.float32) / 1000.0,
        intrinsics=intrinsics,
        T_map_camera=pose,
    )
    return frame, instance


def rotate_frame_cw(frame: PosedFrame) -> PosedFrame:
    return PosedFrame(
        index=frame.index,
        stamp_ns=frame.stamp_ns,
        rgb=rotate_cw(frame.rgb),
        depth_m=rotate_cw(frame.depth_m),
        intrinsics=rotate_intrinsics_cw(frame.intrinsics),
        T_map_camera=rotate_pose_cw(frame.T_map_camera),
    )


def load_upright(root: Path, name: str) -> tuple[PosedFrame, np.ndarray]:
    """The frame rotated upright (image, depth, intrinsics, pose), and its rotated instance image."""
    frame, instance = load_raw(root, name)
    return rotate_frame_cw(frame), rotate_cw(instance)


def world_points(frame: PosedFrame, us: np.ndarray, vs: np.ndarray) -> np.ndarray:
    """Map-frame points of the given pixels (their depth back-projected)."""
    return frame.T_map_camera.apply(frame.intrinsics.backproject(us, vs, frame.depth_m[vs, us]))


def categories(root: Path) -> dict[int, tuple[str, str]]:
    """instance id -> (ADT category, instance name)."""
    objects = json.loads((root / "annotations.json").read_text())["objects"]
    return {int(o["instance_id"]): (o["category"], o["name"]) for o in objects}
