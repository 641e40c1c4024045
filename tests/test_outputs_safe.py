"""A failed command never damages earlier outputs (issue 17, point 4).

Through the real command lines (backend.cli.main, edge_agent.cli.main): a build, map or live that
fails, for any reason and at any point, leaves an earlier run directory byte for byte as it was
(every file hashed before and after) and leaves no partial directory beside it; a non-empty
directory needs --overwrite; recover refuses a file that is not MCAP and writes nothing; an
agent run whose device is missing says so in one line and leaves no capture. The captures are
small real ones (tests/mcap_util.py records them with the real recorder; the slow test renders
the synthetic world and records it with the agent).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest

from backend.cli import main as rag3dsg
from backend.pipeline import BuildConfig
from edge_agent.cli import main as edge_agent
from shared.config import save_config
from shared.run_dir import replaced_run_dir, staged_run_dir
from tests.mcap_util import CapturePlan, record_capture


def tree(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under `root` (directories as 'dir'), or {} when it is absent."""
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))}


def leftovers(path: Path) -> list[str]:
    """Partial or set-aside directories a run left beside `path`."""
    return sorted(p.name for p in path.parent.iterdir() if p.name.startswith(f".{path.name}."))


def one_line_error(capsys, prog: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{prog}: error: "), err
    return err[0]


@pytest.fixture
def capture(tmp_path) -> Path:
    """A small real capture (posed RGB-D frames, IMU, odometry) recorded with the real McapRecorder."""
    record_capture(tmp_path / "captures", CapturePlan(seconds=0.5))
    return tmp_path / "captures" / "cap"


@pytest.fixture
def earlier_run(tmp_path, capture) -> Path:
    """An earlier build run: its saved config and result files. Only their bytes matter here (the
    slow test below does the same with a run the pipeline itself wrote)."""
    run = tmp_path / "runs" / "kitchen"
    run.mkdir(parents=True)
    save_config(BuildConfig(capture=capture, out=run), run / "build_config.yaml")
    (run / "graph.json").write_text('{"nodes": [{"id": 0, "caption": "chair"}], "edges": []}\n')
    (run / "graph.rrd").write_bytes(os.urandom(4096))
    (run / "crops").mkdir()
    (run / "crops" / "0_0.png").write_bytes(os.urandom(512))
    return run


def test_a_non_empty_run_directory_needs_overwrite(capture, earlier_run, capsys):
    before = tree(earlier_run)
    assert rag3dsg(["build", str(capture), "--out", str(earlier_run)]) == 2
    assert "--overwrite" in one_line_error(capsys, "rag3dsg build")
    assert rag3dsg(["map", str(capture), "--out", str(earlier_run)]) == 2
    assert "--overwrite" in one_line_error(capsys, "rag3dsg map")
    assert tree(earlier_run) == before and leftovers(earlier_run) == []


def test_a_build_whose_model_is_missing_leaves_the_earlier_run_byte_identical(tmp_path, capture, earlier_run, capsys):
    before = tree(earlier_run)
    missing = tmp_path / "models" / "yolox_nano.onnx"
    assert rag3dsg(["build", str(capture), "--out", str(earlier_run), "--overwrite",
                    "--models.yolox-onnx", str(missing)]) == 2
    line = one_line_error(capsys, "rag3dsg build")
    assert "--models.yolox-onnx" in line and str(missing) in line
    assert tree(earlier_run) == before and leftovers(earlier_run) == []
    # into a new directory, nothing is created at all
    fresh = tmp_path / "runs" / "fresh"
    assert rag3dsg(["map", str(capture), "--out", str(fresh), "--models.yolox-onnx", str(missing)]) == 2
    assert not fresh.exists() and leftovers(fresh) == []


def test_a_build_of_something_that_is_not_a_capture_leaves_the_earlier_run_byte_identical(tmp_path, earlier_run,
                                                                                           capsys):
    before = tree(earlier_run)
    notes = tmp_path / "notes.mcap"
    notes.write_text("not a capture\n")
    assert rag3dsg(["build", str(notes), "--out", str(earlier_run), "--overwrite"]) == 2
    assert "not an MCAP file" in one_line_error(capsys, "rag3dsg build")
    assert rag3dsg(["build", str(tmp_path / "no-such-capture"), "--out", str(earlier_run), "--overwrite"]) == 2
    assert "no such" in one_line_error(capsys, "rag3dsg build")
    assert tree(earlier_run) == before and leftovers(earlier_run) == []


def test_overwrite_never_replaces_a_folder_that_is_not_a_run_holds_a_capture_or_holds_the_input(
        tmp_path, capture, capsys):
    folder = tmp_path / "documents"
    folder.mkdir()
    (folder / "thesis.tex").write_text("chapter 1\n")
    live_run = tmp_path / "live"  # a live run: its config beside the capture it received
    record_capture(live_run, CapturePlan(seconds=0.2), name="capture")
    save_config(BuildConfig(capture=live_run / "capture", out=live_run), live_run / "build_config.yaml")
    before = {p: tree(p) for p in (folder, live_run, capture.parent)}
    assert rag3dsg(["build", str(capture), "--out", str(folder), "--overwrite"]) == 2
    assert "does not look like a run" in one_line_error(capsys, "rag3dsg build")
    assert rag3dsg(["build", str(capture), "--out", str(live_run), "--overwrite"]) == 2
    assert "holds a capture" in one_line_error(capsys, "rag3dsg build")
    assert rag3dsg(["build", str(live_run / "capture"), "--out", str(live_run), "--overwrite"]) == 2
    assert "holds this command's input" in one_line_error(capsys, "rag3dsg build")
    assert {p: tree(p) for p in before} == before


def test_live_refuses_a_non_empty_run_directory_before_it_follows_anything(earlier_run, capsys):
    before = tree(earlier_run)
    assert rag3dsg(["live", "--robot", "scout", "--out", str(earlier_run)]) == 2
    assert "choose another --out" in one_line_error(capsys, "rag3dsg live")
    assert rag3dsg(["live", "--robot", "scout", "--out", str(earlier_run), "--overwrite"]) == 2
    assert "never replaces a run directory" in capsys.readouterr().err
    assert tree(earlier_run) == before


def test_live_refuses_a_missing_certificate_before_its_run_directory_exists(tmp_path, capsys):
    pytest.importorskip("cryptography")
    out = tmp_path / "live"
    code = rag3dsg(["live", "--robot", "scout", "--out", str(out), "perception.segmenter:simulated",
                    "perception.embedder:simulated", "providers.vlm:simulated", "--world", str(_world(tmp_path)),
                    "--source.zenoh.mode", "client", "--source.zenoh.connect", "tls/localhost:7447",
                    "--source.zenoh.tls.root-ca", str(tmp_path / "ca.pem"), "--source.zenoh.tls.certificate",
                    str(tmp_path / "cert.pem"), "--source.zenoh.tls.private-key", str(tmp_path / "key.pem")])
    assert code == 2 and "ca.pem does not exist" in one_line_error(capsys, "rag3dsg live")
    assert not out.exists()


def _world(tmp_path):
    path = tmp_path / "world.json"
    path.write_text("{}")
    return path


def test_convert_replaces_an_earlier_capture_only_with_overwrite_and_only_once_complete(tmp_path, capsys):
    import shutil

    from tests.test_convert import _tum  # a small TUM RGB-D sequence of real PNG files

    src = _tum(tmp_path)
    capture = tmp_path / "capture"
    assert rag3dsg(["convert", "tum", str(src), "--out", str(capture)]) == 0
    before = tree(capture)
    capsys.readouterr()
    assert rag3dsg(["convert", "tum", str(src), "--out", str(capture)]) == 2
    assert "--overwrite" in one_line_error(capsys, "rag3dsg convert")
    # a sequence whose second colour image is cut off fails while its frames are written
    broken = tmp_path / "rgbd_dataset_freiburg1_cut"
    shutil.copytree(src, broken)
    image = sorted((broken / "rgb").glob("*.png"))[1]
    image.write_bytes(image.read_bytes()[:60])
    assert rag3dsg(["convert", "tum", str(broken), "--out", str(capture), "--overwrite"]) == 2
    assert "could not decode" in one_line_error(capsys, "rag3dsg convert")
    assert tree(capture) == before and leftovers(capture) == []
    assert rag3dsg(["convert", "tum", str(src), "--out", str(capture), "--overwrite", "--max-frames", "2"]) == 0
    assert tree(capture) != before and leftovers(capture) == []


# the mechanism (shared/run_dir.py) --------------------------------------------------------------
@pytest.mark.parametrize("failure", [RuntimeError("disk on fire"), KeyboardInterrupt()])
def test_a_staged_run_that_fails_leaves_the_earlier_one_and_no_partial(earlier_run, failure):
    before = tree(earlier_run)
    with pytest.raises(type(failure)):
        with staged_run_dir(earlier_run, True, ["build_config.yaml"]) as work:
            assert work.parent == earlier_run.parent and work != earlier_run
            (work / "graph.json").write_text("half\n")
            raise failure
    assert tree(earlier_run) == before and leftovers(earlier_run) == []


def test_a_staged_run_replaces_the_earlier_one_only_when_complete_with_the_usual_permissions(earlier_run):
    umask = os.umask(0o022)
    os.umask(umask)
    with staged_run_dir(earlier_run, True, ["build_config.yaml"]) as work:
        (work / "build_config.yaml").write_text("new\n")
        assert (earlier_run / "graph.json").exists()  # the earlier run is whole until the new one is
    assert tree(earlier_run) == {"build_config.yaml": hashlib.sha256(b"new\n").hexdigest()}
    assert earlier_run.stat().st_mode & 0o777 == 0o777 & ~umask and leftovers(earlier_run) == []


def test_a_replaced_run_that_fails_gets_the_earlier_one_back(earlier_run):
    before = tree(earlier_run)
    with pytest.raises(RuntimeError):
        with replaced_run_dir(earlier_run, True, ["build_config.yaml"]) as out:
            assert out == earlier_run and tree(out) == {}
            (out / "capture").mkdir()
            raise RuntimeError("the build failed")
    assert tree(earlier_run) == before and leftovers(earlier_run) == []


# edge-agent recover and info on files that are not MCAP ------------------------------------------
def test_recover_refuses_a_file_that_is_not_mcap_and_writes_nothing(tmp_path, capture, capsys):
    text = tmp_path / "notes" / "readme.md"
    text.parent.mkdir()
    text.write_text("# not MCAP\n" * 100)
    for args in ([str(text)], [str(text), "--out", str(tmp_path / "elsewhere")], [str(capture / "metadata.yaml")]):
        before = tree(tmp_path)
        assert edge_agent(["recover", *args]) == 2
        line = one_line_error(capsys, "edge-agent recover")
        assert "not an MCAP file" in line and ".recovered.mcap" not in line
        assert tree(tmp_path) == before
    # a capture directory with a file that is not MCAP among its .mcap files: refused before anything is written
    (capture / "cap_1.mcap").write_text("copied over by mistake\n")
    before = tree(capture)
    assert edge_agent(["recover", str(capture)]) == 2
    assert "cap_1.mcap is not an MCAP file" in one_line_error(capsys, "edge-agent recover")
    assert tree(capture) == before


def test_recover_still_rebuilds_a_file_cut_off_just_after_its_magic(tmp_path, capture, capsys):
    crashed = tmp_path / "crashed.mcap"
    crashed.write_bytes((capture / "cap_0.mcap").read_bytes()[:40])
    assert edge_agent(["recover", str(crashed)]) == 0
    assert (tmp_path / "crashed.recovered.mcap").exists()


def test_info_on_a_file_of_a_capture_that_is_not_mcap_points_to_the_capture(capture, capsys):
    for name in ("metadata.yaml", "agent_config.yaml"):
        (capture / "agent_config.yaml").write_text("robot: scout\n")
        assert edge_agent(["info", str(capture / name)]) == 2
        line = one_line_error(capsys, "edge-agent info")
        assert f"edge-agent info {capture}`" in line and "recover" not in line


# edge-agent run without its devices ----------------------------------------------------------------
def test_run_without_the_ch110_port_is_one_line_and_no_capture(tmp_path, capsys):
    out = tmp_path / "captures"
    assert edge_agent(["run", "--camera", "none", "--odometry", "none", "--ch110.port", str(tmp_path / "ttyNOPE"),
                       "--out", str(out)]) == 2
    line = one_line_error(capsys, "edge-agent run")
    assert "ttyNOPE does not exist" in line and "--imu none" in line
    assert not out.exists()


def test_run_without_a_realsense_is_one_line_and_no_capture(tmp_path, capsys):
    rs = pytest.importorskip("pyrealsense2")
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    out = tmp_path / "captures"
    assert edge_agent(["run", "--imu", "none", "--odometry", "none", "--out", str(out)]) == 2
    assert "no RealSense camera found" in one_line_error(capsys, "edge-agent run")
    assert not out.exists()


def test_a_source_that_fails_to_start_leaves_no_capture(tmp_path):
    """A device that disappears between the check and the start: the capture, holding only the
    agent's static transforms, is removed and the error goes on."""
    from edge_agent.config import AgentConfig
    from edge_agent.pipeline import EdgePipeline
    from edge_agent.sensors.base import DeviceUnavailable
    from tests.doubles.failing_source import FailingToStart

    config = AgentConfig()
    config.recorder.output_dir, config.recorder.capture_name = tmp_path / "captures", "cap"
    source = FailingToStart(DeviceUnavailable("the camera went away"))
    pipeline = EdgePipeline(config, [source])
    assert (tmp_path / "captures" / "cap").is_dir()
    with pytest.raises(DeviceUnavailable, match="went away"):
        pipeline.run(__import__("threading").Event())
    assert source.stopped and not (tmp_path / "captures" / "cap").exists()


# a real earlier run ---------------------------------------------------------------------------------
@pytest.mark.slow  # renders and records 1 s of the synthetic world, maps it, fails twice, maps again: 7-20 s
def test_a_build_that_fails_while_it_runs_leaves_a_real_earlier_run_byte_identical(tmp_path, capsys):
    from backend.pipeline import MapConfig, build_map
    from shared.config import parse_cli
    from shared.sim.pipeline import SimConfig
    from tests.sim_util import record_sim_capture

    sim = SimConfig(scene="office", seed=7, seconds=1.0, out=tmp_path / "sim")
    sim.camera.rate_hz = 5.0
    capture = record_sim_capture(sim, tmp_path)
    run = tmp_path / "run"
    simulated = ["perception.segmenter:simulated", "perception.embedder:simulated", "--ingest.frame-stride", "1"]
    assert rag3dsg(["map", str(capture), "--out", str(run), *simulated]) == 0
    before = tree(run)
    assert "objects.json" in before and "map_config.yaml" in before
    capsys.readouterr()
    # fails while reading the capture, after the partial directory was made
    assert rag3dsg(["build", str(capture), "--out", str(run), "--overwrite", *simulated, "providers.vlm:simulated",
                    "--ingest.max-pair-delta-s", "1e-9"]) == 2
    assert "camera pose" in capsys.readouterr().err
    assert tree(run) == before and leftovers(run) == []
    # Ctrl-C in the middle of mapping
    config = parse_cli(MapConfig, [str(capture), "--out", str(run), "--overwrite", *simulated])

    def interrupt(*_args):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        build_map(config, progress=interrupt)
    assert tree(run) == before and leftovers(run) == []
    # and a run that completes takes the earlier one's place
    assert rag3dsg(["map", str(capture), "--out", str(run), "--overwrite", *simulated, "--ingest.max-frames", "2"]) == 0
    after = tree(run)
    assert after != before and "objects.json" in after and leftovers(run) == []
