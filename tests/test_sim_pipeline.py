"""`rag3dsg sim` end to end on short runs: files, counts, read-back and determinism."""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.cli import main as rag3dsg
from shared.sim.pipeline import SimConfig, run_sim
from shared.sim.recording import SimRecording


def short_config(tmp_path, name="run", seed=3, seconds=0.5, scene="office") -> SimConfig:
    return SimConfig(scene=scene, seed=seed, seconds=seconds, out=tmp_path / name)


@pytest.fixture(scope="module")
def office_run(tmp_path_factory):
    config = short_config(tmp_path_factory.mktemp("sim"), seconds=1.0)
    run_sim(config)
    return SimRecording(config.out)


def test_a_run_has_every_stream_at_its_rate(office_run):
    frames = list(office_run.frames())
    assert 28 <= len(frames) <= 31  # 30 Hz for 1 s
    imu_times, imu_values = office_run.imu()
    assert imu_values.shape[1] == 13 and 195 <= len(imu_times) <= 201
    lio_times, _ = office_run.lio()
    assert 9 <= len(lio_times) <= 11
    assert office_run.verify() == []
    assert len(office_run.camera_poses()) == len(frames)


def test_frames_read_back_with_matching_ids_and_poses(office_run):
    frame = next(iter(office_run.frames()))
    color, depth, instance = frame.load_color(), frame.load_depth_mm(), frame.load_instance()
    height, width = office_run.calibration.intrinsics.height, office_run.calibration.intrinsics.width
    assert color.shape == (height, width, 3) and depth.shape == instance.shape == (height, width)
    ids = {o.id for o in office_run.world.objects}
    assert set(np.unique(instance)) - {0} <= ids
    assert (depth > 0).mean() > 0.5  # a closed room: most pixels have valid depth
    # The camera pose in ground truth puts the camera at the mast height above the floor.
    pose = office_run.camera_poses()[frame.index]
    assert 0.9 < pose.translation[2] < 1.2


def test_device_clocks_differ_from_true_time_but_stay_ordered(office_run):
    imu_times, _ = office_run.imu()
    assert (np.diff(imu_times[:, 1]) > 0).all()
    assert (imu_times[:, 2] >= imu_times[:, 0]).all()  # received after it happened


@pytest.mark.slow  # 4-8 s: the fast lane keeps within its 4-minute budget; .ci/run runs the slow lane
def test_the_same_seed_gives_identical_files_and_another_seed_does_not(tmp_path):
    a, b, c = (short_config(tmp_path, n, seed=s) for n, s in (("a", 11), ("b", 11), ("c", 12)))
    for config in (a, b, c):
        run_sim(config)
    manifest = {name: json.loads((tmp_path / name / "manifest.json").read_text())["sha256"] for name in "abc"}
    # The saved config names its own output directory; every data file must be byte-identical.
    for name in "abc":
        manifest[name].pop("sim_config.yaml")
    assert len(manifest["a"]) > 10 and manifest["a"] == manifest["b"]
    differing = {k for k, v in manifest["a"].items() if manifest["c"].get(k) != v}
    assert "world.json" in differing and "imu.csv" in differing


def test_cli_writes_a_run_and_refuses_to_overwrite_it(tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["sim", "--scene", "kitchen", "--seed", "5", "--seconds", "0.2", "--out", str(out)]
    assert rag3dsg(args) == 0
    assert "frames" in capsys.readouterr().out
    assert (out / "sim_config.yaml").exists() and SimRecording(out).world.scene == "kitchen"
    assert rag3dsg(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert rag3dsg([*args, "--overwrite"]) == 0


def test_cli_names_an_unknown_scene(tmp_path, capsys):
    assert rag3dsg(["sim", "--scene", "garage", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "garage" in err and "office" in err


def test_saved_config_reproduces_the_run(tmp_path):
    first = short_config(tmp_path, "first", seed=21, seconds=0.3)
    run_sim(first)
    again = tmp_path / "again"
    assert rag3dsg(["sim", "--config", str(first.out / "sim_config.yaml"), "--out", str(again)]) == 0
    first_files = json.loads((first.out / "manifest.json").read_text())["sha256"]
    again_files = json.loads((again / "manifest.json").read_text())["sha256"]
    for name in ("world.json", "imu.csv", "lio.csv", "camera/depth/000003.png"):
        assert first_files[name] == again_files[name], name
