"""Benchmark of MCAP chunk compression for the capture recorder: CPU and bytes per RGB-D frame.

    python -m benchmarks.mcap_compression [--frames 300] [--distinct 12] [--run-dir RUN]

Depth frames (640x480 16UC1, D435 noise model) and colour frames come from the synthetic
office world (seed 7) rendered along its patrol loop, or from a `rag3dsg sim` run directory
(--run-dir). `--distinct` frames are rendered (rendering is not timed) and cycled to make
`--frames`. Colour is JPEG-encoded once beforehand; the figure printed for JPEG encoding is
measured separately. Then the same messages go through McapRecorder with each chunk
compression and the CPU time (time.process_time, this process only, so I/O waits are not
counted) of the writes and the final close is divided by the number of frames. For context it
also times PNG-encoding the depth frames (the alternative to compressing chunks).
Nothing here is a pass/fail test; the figures go into BENCHMARKS.md and RecorderConfig.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import describe_machine
from shared.capture.recorder import McapRecorder, RecorderConfig
from shared import messages
from shared.topics import COLOR_IMAGE, DEPTH_IMAGE

FRAME_PERIOD_NS = 33_333_333
START_NS = 1_700_000_000_000_000_000
JPEG_QUALITY = 90


def rendered_frames(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """n (RGB uint8, depth uint16 mm) pairs along the office patrol loop, noise on."""
    from shared.frames import Extrinsics
    from shared.sim.render import Renderer
    from shared.sim.scenes import generate_world
    from shared.sim.trajectory import Trajectory

    world = generate_world("office", 7)
    trajectory = Trajectory.from_loop(world.patrol_loop, None, 20.0)
    renderer = Renderer(world)
    T_base_camera = Extrinsics().T_base_camera()
    times = np.linspace(1.0, trajectory.duration_s - 0.5, n)
    frames = []
    for i, t in enumerate(times):
        frame = renderer.render(trajectory.pose(float(t)) @ T_base_camera, np.random.default_rng(i))
        frames.append((frame.color, frame.depth_mm))
    return frames


def run_dir_frames(run_dir: Path, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    import cv2

    color_paths = sorted((run_dir / "camera" / "color").glob("*.png"))[:n]
    if not color_paths:
        raise ValueError(f"{run_dir} has no camera/color/*.png (is it a `rag3dsg sim` run directory?)")
    frames = []
    for path in color_paths:
        color = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        depth = cv2.imread(str(run_dir / "camera" / "depth" / path.name), cv2.IMREAD_UNCHANGED)
        frames.append((color, depth.astype(np.uint16)))
    return frames


def encode_jpeg(rgb: np.ndarray) -> bytes:
    import cv2

    ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return data.tobytes()


def cpu_ms_per_frame(function, items) -> float:
    start = time.process_time()
    for item in items:
        function(item)
    return 1000 * (time.process_time() - start) / len(items)


def bench_compression(compression: str, depth_cdr: list[bytes], color_cdr: list[bytes], n: int,
                      chunk_size: int) -> tuple[float, float]:
    """(CPU ms per RGB-D frame pair, bytes per pair) of recording n frame pairs."""
    with tempfile.TemporaryDirectory() as tmp:
        recorder = McapRecorder(RecorderConfig(output_dir=Path(tmp), capture_name="bench", compression=compression,
                                               chunk_size_bytes=chunk_size, min_free_disk_bytes=0,
                                               resume_free_disk_bytes=0))
        start = time.process_time()
        for i in range(n):
            stamp = START_NS + i * FRAME_PERIOD_NS
            recorder.write(COLOR_IMAGE, color_cdr[i % len(color_cdr)], stamp + 5_000_000, stamp)
            recorder.write(DEPTH_IMAGE, depth_cdr[i % len(depth_cdr)], stamp + 6_000_000, stamp)
        recorder.close()
        cpu = time.process_time() - start
        size = sum(path.stat().st_size for path in recorder.stats().files)
    return 1000 * cpu / n, size / n


def main() -> None:
    import cv2

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="RGB-D frame pairs written per compression")
    parser.add_argument("--distinct", type=int, default=12, help="distinct frames rendered and cycled")
    parser.add_argument("--run-dir", type=Path, default=None, help="read frames from a `rag3dsg sim` run instead")
    parser.add_argument("--chunk-size", type=int, default=RecorderConfig().chunk_size_bytes)
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs per compression")
    options = parser.parse_args()

    print(f"machine: {describe_machine()}")
    frames = run_dir_frames(options.run_dir, options.distinct) if options.run_dir else rendered_frames(options.distinct)
    jpeg_ms = cpu_ms_per_frame(encode_jpeg, [c for c, _ in frames] * 3)
    png_ms = cpu_ms_per_frame(lambda d: cv2.imencode(".png", d), [d for _, d in frames] * 3)
    jpegs = [encode_jpeg(color) for color, _ in frames]
    pngs = [cv2.imencode(".png", depth)[1].tobytes() for _, depth in frames]
    color_cdr = [messages.encode(messages.compressed_image(0, "camera_color_optical_frame", "jpeg", j)) for j in jpegs]
    depth_cdr = [messages.encode(messages.depth_image_16uc1(0, "camera_color_optical_frame", d)) for _, d in frames]
    print(f"{options.frames} frame pairs cycled from {len(frames)} distinct, chunk size {options.chunk_size} bytes")
    print(f"JPEG colour encode (quality {JPEG_QUALITY}): {jpeg_ms:.2f} ms/frame, {np.mean([len(j) for j in jpegs]) / 1e3:.1f} kB")
    print(f"PNG depth encode (OpenCV default level): {png_ms:.2f} ms/frame, {np.mean([len(p) for p in pngs]) / 1e3:.1f} kB "
          f"(raw {depth_cdr[0].__len__() / 1e3:.1f} kB)")
    print("chunk compression | CPU ms per RGB-D pair | kB per pair | CPU share of one core at 30 Hz")
    for compression in ("none", "lz4", "zstd"):
        runs = [bench_compression(compression, depth_cdr, color_cdr, options.frames, options.chunk_size)
                for _ in range(options.repeats)]
        cpu_ms, size = min(runs)
        print(f"{compression:>17} | {cpu_ms:21.2f} | {size / 1e3:11.1f} | {cpu_ms * 30 / 1000:.3f}")


if __name__ == "__main__":
    main()
