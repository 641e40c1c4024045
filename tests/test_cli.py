"""Both command lines: dispatch, help text from config docstrings, positional arguments and aliases
from tyro markers, `--config` for every command, user errors as one line, bugs with their traceback."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from backend.cli import main as rag3dsg
from edge_agent.cli import main as edge_agent
from shared.cli import dispatch
from shared.config import parse_cli, save_config
from shared.errors import InputError, UserError

REPO = Path(__file__).resolve().parents[1]


def flat(text: str) -> str:
    """A message as words, whatever box tyro drew around it and wherever it wrapped it."""
    return " ".join(text.replace("│", " ").replace("|", " ").split())


def test_rag3dsg_lists_its_commands(capsys):
    assert rag3dsg(["--help"]) == 0
    out = capsys.readouterr().out
    assert "sim" in out and "demo" in out


def test_unknown_command_is_a_usage_error(capsys):
    assert rag3dsg(["fly"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'fly'" in err and "usage: rag3dsg COMMAND" in err  # nothing close: the commands
    assert edge_agent(["fly"]) == 2


@pytest.mark.parametrize("main, prog, typed, meant", [
    (rag3dsg, "rag3dsg", "buidl", "build"), (rag3dsg, "rag3dsg", "evl", "eval"), (rag3dsg, "rag3dsg", "convrt", "convert"),
    (edge_agent, "edge-agent", "recovr", "recover"), (edge_agent, "edge-agent", "rnu", "run"),
])
def test_a_mistyped_command_gets_the_closest_one_suggested(main, prog, typed, meant, capsys):
    assert main([typed, "--out", "x"]) == 2
    captured = capsys.readouterr()
    assert captured.err == f"{prog}: unknown command {typed!r} (did you mean {meant!r}?)\n" and captured.out == ""


def test_both_command_lines_print_the_installed_version(capsys):
    from importlib import metadata

    version = metadata.version("rag3dsg")
    assert rag3dsg(["--version"]) == 0 and capsys.readouterr().out == f"rag3dsg {version}\n"
    assert edge_agent(["--version"]) == 0 and capsys.readouterr().out == f"edge-agent {version}\n"
    assert rag3dsg(["--help"]) == 0 and "rag3dsg --version" in capsys.readouterr().out
    installed = subprocess.run([str(Path(sys.executable).parent / "edge-agent"), "--version"], capture_output=True, text=True)
    assert installed.returncode == 0 and installed.stdout == f"edge-agent {version}\n"


def test_sim_help_shows_the_config_docstrings():
    result = subprocess.run([sys.executable, "-m", "backend.cli", "sim", "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    assert "Seed of everything random in the run" in result.stdout
    assert "--imu.*" in result.stdout and "IMU rate, noise, biases and clock" in result.stdout  # the summary
    full = subprocess.run([sys.executable, "-m", "backend.cli", "sim", "--help-all"], capture_output=True, text=True)
    assert full.returncode == 0 and "--imu.rate-hz" in full.stdout


def test_edge_agent_topics_prints_the_contract(capsys):
    assert edge_agent(["topics", "--robot", "scout7"]) == 0
    out = capsys.readouterr().out
    assert "rag3dsg/scout7/imu/data" in out and "sensor_msgs/msg/Imu" in out


@pytest.mark.parametrize("bad", ["a/b", "robot*", ""])
def test_edge_agent_rejects_a_robot_name_that_is_not_one_key_chunk(bad, capsys):
    assert edge_agent(["topics", "--robot", bad]) == 2
    assert "robot name" in flat(capsys.readouterr().err)


def test_the_robot_config_in_deploy_loads_and_is_complete():
    from pathlib import Path

    from edge_agent.config import AgentConfig
    from shared.config import config_to_dict, load_config

    path = Path(__file__).resolve().parents[1] / "deploy" / "jetson" / "agent.yaml"
    load_config(AgentConfig, path)  # AgentConfig checks itself when built
    # Every field of the current config appears in the file, so a new field cannot be forgotten there.
    def keys(d, prefix=""):
        return {prefix + k for k in d} | {x for k, v in d.items() if isinstance(v, dict) for x in keys(v, f"{prefix}{k}.")}
    import yaml

    assert keys(config_to_dict(AgentConfig())) == keys(yaml.safe_load(path.read_text()))


def test_convert_writes_a_capture_the_edge_tools_read(team_shared, tmp_path, capsys):
    from backend.ingest.capture_reader import count_posed_frames

    out = tmp_path / "kitchen"
    assert rag3dsg(["convert", "7scenes", str(team_shared / "data" / "7scenes-redkitchen"), "--out", str(out),
                    "--max-frames", "4"]) == 0
    printed = capsys.readouterr().out
    assert "4 frames" in printed and "rotated by" in printed  # the map frame is turned z up, and says so
    assert count_posed_frames(out) == 4
    from backend.ingest.converters.writer import read_conversion_record

    assert read_conversion_record(out)["up_method"] == "trajectory, level plane"
    assert rag3dsg(["convert", "7scenes", str(team_shared / "data" / "7scenes-redkitchen"), "--out", str(tmp_path / "y"),
                    "--max-frames", "1", "--up=-y"]) == 0
    assert read_conversion_record(tmp_path / "y")["up_in_dataset"] == [0.0, -1.0, 0.0]
    assert edge_agent(["info", str(out)]) == 0
    assert "4 of 4 colour frames" in capsys.readouterr().out


def test_convert_names_a_missing_dataset(tmp_path, capsys):
    assert rag3dsg(["convert", "tum", str(tmp_path / "nope"), "--out", str(tmp_path / "x")]) == 2
    assert "nope" in capsys.readouterr().err


# every command: --help, positional arguments -----------------------------------------------
@pytest.mark.parametrize("main, command, positional", [
    (rag3dsg, "sim", []), (rag3dsg, "demo", []), (rag3dsg, "convert", ["FORMAT", "SRC"]),
    (rag3dsg, "map", ["CAPTURE"]), (rag3dsg, "build", ["CAPTURE"]), (rag3dsg, "live", []), (rag3dsg, "eval", ["RUN"]),
    (edge_agent, "run", []), (edge_agent, "info", ["PATH"]), (edge_agent, "recover", ["PATH"]), (edge_agent, "topics", []),
], ids=lambda value: value if isinstance(value, str) else None)
def test_every_command_has_help_that_names_its_positional_arguments(main, command, positional, capsys):
    assert main([command, "--help"]) == 0
    text = capsys.readouterr().out
    usage = text.splitlines()[0]
    assert usage.startswith("usage: ") and f" {command} " in usage, usage
    assert [word for word in usage.split() if word in positional] == positional, usage
    assert "--config FILE.yaml" in text
    for name in positional:  # a positional argument, not also a flag
        assert f"--{name.lower()} " not in text


def test_the_live_command_takes_robot_as_short_for_source_robot(capsys):
    from backend.live import LiveConfig

    long = parse_cli(LiveConfig, ["--source.robot", "scout7"])
    assert long.source.robot == "scout7"
    assert parse_cli(LiveConfig, ["--robot", "scout7"]) == long
    assert parse_cli(LiveConfig, ["--robot=scout7"]) == long
    assert rag3dsg(["live", "--help-all"]) == 0
    assert "--robot STR, --source.robot STR" in capsys.readouterr().out


# convert: every ConvertConfig field, from flags or --config ----------------------------------
CONVERT_VALUES = {  # a valid value other than the default, for every ConvertConfig field
    "frame_stride": 2, "max_frames": 3, "skip_frames": 1, "capture_name": "kitchen", "depth_scale": 5000.0,
    "jpeg_quality": 80, "frame_rate_hz": 15.0, "max_association_s": 0.05, "intrinsics": (500.0, 501.0, 320.0, 240.0),
    "register_depth": False, "up": "-y",
}
CONVERT_FLAGS = ["--frame-stride", "2", "--max-frames", "3", "--skip-frames", "1", "--capture-name", "kitchen",
                 "--depth-scale", "5000", "--jpeg-quality", "80", "--frame-rate-hz", "15", "--max-association-s", "0.05",
                 "--intrinsics", "500", "501", "320", "240", "--no-register-depth", "--up=-y"]


@pytest.fixture
def converted(monkeypatch):
    """Runs `rag3dsg convert ...` up to the conversion and returns what convert() was given."""
    import backend.ingest.converters as converters

    calls = []

    def fake_convert(format, src, out, config, overwrite=False):
        calls.append((format, Path(src), Path(out), config))
        raise KeyboardInterrupt  # stop here: the arguments are what is tested

    monkeypatch.setattr(converters, "convert", fake_convert)

    def run(args: list[str]):
        with pytest.raises(KeyboardInterrupt):
            rag3dsg(["convert", *args])
        return calls.pop()

    return run


def test_convert_takes_every_convert_config_field_as_a_flag(converted, tmp_path):
    from backend.ingest.converters import ConvertConfig

    assert set(CONVERT_VALUES) == {f.name for f in dataclasses.fields(ConvertConfig)}, "a new field needs a value here"
    format, src, out, config = converted(["tum", str(tmp_path / "seq"), "--out", str(tmp_path / "cap"), *CONVERT_FLAGS])
    assert (format, src, out) == ("tum", tmp_path / "seq", tmp_path / "cap")
    assert {name: getattr(config, name) for name in CONVERT_VALUES} == CONVERT_VALUES


def test_convert_takes_a_config_file_and_flags_override_it(converted, tmp_path):
    from backend.ingest.converters import ConvertCommandConfig

    saved = ConvertCommandConfig(format="7scenes", src=tmp_path / "seq", out=tmp_path / "cap", **CONVERT_VALUES)
    path = save_config(saved, tmp_path / "convert.yaml")
    assert converted(["--config", str(path)])[3] == saved  # the file gives FORMAT, SRC and --out too
    format, src, out, config = converted(["--config", str(path), "replica", str(tmp_path / "other"), "--max-frames", "9"])
    assert (format, src, out, config.max_frames, config.up) == ("replica", tmp_path / "other", tmp_path / "cap", 9, "-y")


@pytest.mark.parametrize("args, message", [
    (["kitti", "src", "--out", "x"], "unknown dataset format 'kitti'"),
    (["tum", "src", "--out", "x", "--frame-stride", "0"], "frame_stride must be >= 1"),
    (["tum", "src"], "--out"),
    (["tum"], "SRC"),
])
def test_convert_rejects_bad_arguments_as_usage_errors(args, message, capsys):
    assert rag3dsg(["convert", *args]) == 2
    assert message in flat(capsys.readouterr().err)


# map, build, eval: the positional argument, saved configs ----------------------------------
@pytest.fixture
def stage_config(monkeypatch):
    """Runs `rag3dsg COMMAND ...` up to the stage and returns the config the stage was given."""
    import backend.eval.scoring
    import backend.pipeline

    calls = []

    def stop(config, *args, **kwargs):
        calls.append(config)
        raise KeyboardInterrupt

    for module, name in ((backend.pipeline, "build_map"), (backend.pipeline, "build_graph"),
                         (backend.eval.scoring, "run_eval")):
        monkeypatch.setattr(module, name, stop)

    def run(args: list[str]):
        with pytest.raises(KeyboardInterrupt):
            rag3dsg(args)
        return calls.pop()

    return run


def test_map_and_build_take_the_capture_as_a_positional_argument(stage_config, tmp_path):
    from backend.pipeline import BuildConfig, MapConfig

    mapped = stage_config(["map", str(tmp_path / "cap"), "--out", str(tmp_path / "run")])
    assert type(mapped) is MapConfig and mapped.capture == tmp_path / "cap" and mapped.out == tmp_path / "run"
    built = stage_config(["build", str(tmp_path / "cap"), "--ingest.max-frames", "6"])
    assert type(built) is BuildConfig and built.capture == tmp_path / "cap" and built.ingest.max_frames == 6
    assert stage_config(["build"]).capture == BuildConfig().capture  # the default, as before


def test_build_loads_a_saved_build_config(stage_config, tmp_path):
    from backend.pipeline import BuildConfig

    saved = dataclasses.replace(BuildConfig(), capture=tmp_path / "cap", out=tmp_path / "first")
    path = save_config(saved, tmp_path / "first" / BuildConfig.saved_as)
    assert path.read_text().startswith("# BuildConfig: ")
    assert stage_config(["build", "--config", str(path)]) == saved
    again = stage_config(["build", "--config", str(path), str(tmp_path / "other"), "--out", str(tmp_path / "second")])
    assert again == dataclasses.replace(saved, capture=tmp_path / "other", out=tmp_path / "second")


def test_eval_takes_the_run_as_a_positional_argument_and_requires_gt(stage_config, tmp_path, capsys):
    from backend.eval.scoring import EvalConfig

    config = stage_config(["eval", str(tmp_path / "run"), "--gt", str(tmp_path / "gt.yaml")])
    assert type(config) is EvalConfig and config.run == tmp_path / "run" and config.gt == tmp_path / "gt.yaml"
    assert rag3dsg(["eval", str(tmp_path / "run")]) == 2
    assert "--gt" in flat(capsys.readouterr().err)


# the edge tools: info, recover, topics through the same parser --------------------------------
def test_info_recover_and_topics_take_config_files(tmp_path, capsys):
    from edge_agent.cli import InfoConfig, RecoverConfig, TopicsConfig

    assert parse_cli(InfoConfig, ["cap", "--gap-threshold-s", "0.5"]) == InfoConfig(Path("cap"), 0.5)
    path = save_config(RecoverConfig(Path("cap"), out=Path("elsewhere")), tmp_path / "recover.yaml")
    assert parse_cli(RecoverConfig, ["--config", str(path)]) == RecoverConfig(Path("cap"), out=Path("elsewhere"))
    assert edge_agent(["topics", "--config", str(save_config(TopicsConfig("scout9"), tmp_path / "topics.yaml"))]) == 0
    assert "rag3dsg/scout9/imu/data" in capsys.readouterr().out


def test_recover_refuses_output_and_out_together(tmp_path, capsys):
    assert edge_agent(["recover", str(tmp_path), "--output", "a.mcap", "--out", str(tmp_path / "b")]) == 2
    assert "not both" in flat(capsys.readouterr().err)


# errors: a user's as one line with exit 2, a bug with its traceback ---------------------------
def test_a_user_error_inside_a_command_is_one_line_and_exit_2(tmp_path, capsys):
    recovered = tmp_path / "cap_0.recovered.mcap"
    recovered.write_bytes(b"")
    assert edge_agent(["recover", str(recovered)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("edge-agent recover: error: ") and "itself a recovered file" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_dispatch_prints_user_errors_as_one_line(capsys):
    def fails(args):
        raise InputError("the capture is\nnot what it should be")

    def missing(args):
        raise FileNotFoundError("no such capture: x")

    commands = {"fails": (fails, ""), "missing": (missing, "")}
    assert dispatch("prog", commands, ["fails"]) == 2
    assert capsys.readouterr().err == "prog fails: error: the capture is not what it should be\n"
    assert dispatch("prog", commands, ["missing"]) == 2
    assert capsys.readouterr().err == "prog missing: error: no such capture: x\n"
    assert issubclass(InputError, UserError) and issubclass(InputError, ValueError)


def test_dispatch_returns_the_parsers_exit_code():
    def exits(args):
        sys.exit(int(args[0]))

    assert dispatch("prog", {"exits": (exits, "")}, ["exits", "0"]) == 0
    assert dispatch("prog", {"exits": (exits, "")}, ["exits", "2"]) == 2


def test_a_value_error_in_a_command_is_a_bug_and_keeps_its_traceback():
    def buggy(args):
        raise ValueError("boom")

    with pytest.raises(ValueError, match="boom"):
        dispatch("prog", {"buggy": (buggy, "")}, ["buggy"])
    code = ("import sys\nfrom shared.cli import dispatch\n"
            "def buggy(args):\n    raise ValueError('boom')\n"
            "sys.exit(dispatch('prog', {'buggy': (buggy, '')}, ['buggy']))\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 1
    assert "Traceback (most recent call last)" in result.stderr and "ValueError: boom" in result.stderr
    assert "error: boom" not in result.stderr


def test_a_reader_that_stops_early_gets_no_traceback():
    """`rag3dsg build --help-all | head -1`: the pipe closes under the help; no BrokenPipeError traceback."""
    import subprocess
    import sys

    process = subprocess.Popen([sys.executable, "-m", "backend.cli", "build", "--help-all"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, bufsize=0)
    assert process.stdout.read(10)
    process.stdout.close()
    stderr = process.stderr.read().decode()
    assert process.wait(60) in (0, 141) and "Traceback" not in stderr and "BrokenPipe" not in stderr, stderr
