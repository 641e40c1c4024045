"""shared.config: YAML -> typed configs, self-documenting saves, the CLI (file, then flags)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Annotated

import pytest
import tyro

from shared.camera import CameraIntrinsics
from shared.config import (
    ConfigError,
    config_to_dict,
    config_to_yaml,
    field_docs,
    load_config,
    missing_field_docs,
    parse_cli,
    save_config,
)
from shared.frames import Extrinsics
from shared.errors import UserError


class Mode(Enum):
    LIVE = "live"
    OFFLINE = "offline"


@dataclass
class ImuSection:
    """IMU settings for the test."""

    rate_hz: float = 200.0
    """Sample rate, Hz."""
    port: Path = Path("dev/ttyUSB0")
    """Serial port, relative for the test."""
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Gyro bias, rad/s."""


@dataclass
class RunConfig:
    """A small nested config used only by these tests."""

    name: str = "office"
    """Run name."""
    frames: int = 10
    """How many frames to record."""
    mode: Mode = Mode.LIVE
    """Live streaming or offline replay."""
    camera: CameraIntrinsics = field(default_factory=lambda: CameraIntrinsics(fx=600.0))
    """Colour camera intrinsics (parent default: fx = 600)."""
    imu: ImuSection = field(default_factory=ImuSection)
    """The IMU.

    Second paragraph of the doc."""
    tags: dict[str, str] = field(default_factory=lambda: {"site": "lab"})
    """Free-form labels."""
    note: str | None = None
    """Optional note."""
    spare_imu: ImuSection | None = None
    """A second IMU, if fitted."""


@dataclass
class Undocumented:
    """A config that forgets one docstring, nested one level down."""

    inner: ImuSection = field(default_factory=ImuSection)
    """Documented."""
    forgotten: int = 1


@dataclass
class Outer:
    """Nests a class with an undocumented field."""

    child: Undocumented = field(default_factory=Undocumented)
    """The child."""


@dataclass
class DerivedImu(ImuSection):
    """Adds a field and redeclares one without a docstring."""

    extra: bool = False
    """A new flag."""
    rate_hz: float = 100.0


@dataclass
class NeedsRobot:
    """Has a field without a default."""

    robot: str
    """Robot name (required)."""
    frames: int = 1
    """Frames."""


@dataclass
class Job:
    """A command config with a required positional argument, a positional with a default and a check."""

    source: tyro.conf.Positional[Annotated[Path, tyro.conf.arg(metavar="SOURCE")]]
    """Where to read from."""
    target: tyro.conf.Positional[Annotated[Path, tyro.conf.arg(metavar="TARGET")]] = Path("out")
    """Where to write."""
    retries: int = 0
    """Tries after the first."""

    def __post_init__(self) -> None:
        if self.retries < 0:
            raise ConfigError(f"retries must be >= 0, got {self.retries}")


def write(tmp_path: Path, text: str, name: str = "office.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_defaults_without_file_and_from_empty_file(tmp_path):
    assert load_config(RunConfig) == RunConfig()
    assert load_config(RunConfig, write(tmp_path, "")) == RunConfig()
    assert load_config(RunConfig, write(tmp_path, "# only a comment\n")) == RunConfig()


def test_load_file_converts_types(tmp_path):
    path = write(tmp_path, "frames: 3\nmode: offline\nimu:\n  rate_hz: 400\n  port: a/b\n  gyro_bias: [1, 2, 3.5]\n"
                           "camera:\n  width: 320\nnote: '1e-3'\n")
    cfg = load_config(RunConfig, path)
    assert cfg.frames == 3 and cfg.mode is Mode.OFFLINE
    assert cfg.imu.rate_hz == 400.0 and type(cfg.imu.rate_hz) is float
    assert cfg.imu.port == Path("a/b") and cfg.imu.gyro_bias == (1.0, 2.0, 3.5)
    # a partial nested section keeps the parent's default (fx = 600), not CameraIntrinsics' 615
    assert cfg.camera.width == 320 and cfg.camera.fx == 600.0 and cfg.camera.height == 480
    assert cfg.note == "1e-3"


def test_yaml_1_1_exponent_text_is_a_float(tmp_path):
    assert load_config(RunConfig, write(tmp_path, "imu: {rate_hz: 1e3}\n")).imu.rate_hz == 1000.0


def test_flags_override_the_file_and_keep_its_other_values(tmp_path):
    path = write(tmp_path, "frames: 3\nimu:\n  rate_hz: 400\n  port: a/b\n")
    cfg = parse_cli(RunConfig, ["--config", str(path), "--imu.rate-hz", "100", "--camera.cx", "1.5", "--name", "corridor",
                                "--tags.site", "hall", "--imu.gyro-bias", "0.1", "0.2", "0.3", "--note", "None"])
    assert cfg.frames == 3 and cfg.imu.rate_hz == 100.0 and cfg.imu.port == Path("a/b")
    assert cfg.camera.cx == 1.5 and cfg.camera.fx == 600.0  # the parent's default for the rest of the section
    assert cfg.name == "corridor" and cfg.tags == {"site": "hall"} and cfg.imu.gyro_bias == (0.1, 0.2, 0.3)
    assert cfg.note is None


def test_save_load_round_trip_and_comments(tmp_path):
    cfg = RunConfig(imu=ImuSection(rate_hz=123.25), mode=Mode.OFFLINE, note="multi\nline: text",
                    tags={"x y": "1", "z": "true"})
    out = save_config(cfg, tmp_path / "run" / "config.yaml")
    text = out.read_text()
    assert load_config(RunConfig, out) == cfg
    assert text == config_to_yaml(cfg)  # deterministic
    lines = text.splitlines()
    assert lines[0] == "# RunConfig: A small nested config used only by these tests."
    assert lines[lines.index("imu:") - 3:lines.index("imu:")] == ["# The IMU.", "#", "# Second paragraph of the doc."]
    assert "  # Sample rate, Hz.\n  rate_hz: 123.25\n" in text
    assert "# How many frames to record.\nframes: 10\n" in text
    assert "mode: offline\n" in text and "gyro_bias: [0.0, 0.0, 0.0]" in text


def test_round_trip_of_project_types(tmp_path):
    @dataclass
    class WithProjectTypes:
        extrinsics: Extrinsics = field(default_factory=Extrinsics)
        """Sensor mounts."""

    cfg = WithProjectTypes()
    cfg.extrinsics.base_to_camera_link.rpy_deg = [0.0, 12.5, 0.0]
    path = save_config(cfg, tmp_path / "x.yaml")
    back = load_config(WithProjectTypes, path)
    assert back == cfg and back.extrinsics.base_to_camera_link.xyz == [0.12, 0.0, 1.05]


def test_round_trip_of_awkward_strings(tmp_path):
    cfg = RunConfig(note="multi\nline: text\n  indented\n", tags={"k": "v\n\nw", "it's": "#not a comment", "": "yes"},
                    camera=CameraIntrinsics(distortion_model="a\n\nb  c " + "x" * 200))
    text = config_to_yaml(cfg)
    assert load_config(RunConfig, save_config(cfg, tmp_path / "awkward.yaml")) == cfg
    assert all(line == line.rstrip() for line in text.splitlines())


def test_optional_nested_section(tmp_path):
    cfg = load_config(RunConfig, write(tmp_path, "spare_imu:\n  rate_hz: 5\n"))
    assert cfg.spare_imu == ImuSection(rate_hz=5.0)
    assert load_config(RunConfig, save_config(cfg, tmp_path / "saved.yaml")) == cfg
    assert load_config(RunConfig, write(tmp_path, "spare_imu:\n  port: x\n")).spare_imu == ImuSection(port=Path("x"))
    assert "spare_imu: null\n" in config_to_yaml(RunConfig())
    with pytest.raises(ConfigError, match=r"office\.yaml: unknown field 'spare_imu\.rate'"):
        load_config(RunConfig, write(tmp_path, "spare_imu:\n  rate: 5\n"))


def test_required_fields(tmp_path):
    assert load_config(NeedsRobot, write(tmp_path, "robot: scout\n")) == NeedsRobot("scout")
    with pytest.raises(ConfigError, match=r"office\.yaml: missing required field 'robot'"):
        load_config(NeedsRobot, write(tmp_path, "frames: 2\n"))


def test_config_to_dict():
    d = config_to_dict(RunConfig())
    assert d["imu"] == {"rate_hz": 200.0, "port": "dev/ttyUSB0", "gyro_bias": [0.0, 0.0, 0.0]}
    assert d["mode"] == "live" and d["camera"]["fx"] == 600.0


def test_unknown_field_names_file_and_path(tmp_path):
    path = write(tmp_path, "camera:\n  fxx: 1\n")
    with pytest.raises(ConfigError, match=r"office\.yaml: unknown field 'camera\.fxx'") as info:
        load_config(RunConfig, path)
    assert str(path) in str(info.value) and "fx" in str(info.value)
    with pytest.raises(ConfigError, match=r"office\.yaml: unknown field 'nme'"):
        load_config(RunConfig, write(tmp_path, "nme: x\n"))


@pytest.mark.parametrize("text, field_path, expected, got", [
    ("imu:\n  rate_hz: fast\n", "imu.rate_hz", "expects float", "'fast'"),
    ("frames: 2.5\n", "frames", "expects int", "2.5"),
    ("frames: true\n", "frames", "expects int", "True"),
    ("camera:\n  fx: true\n", "camera.fx", "expects float", "True"),
    ("imu:\n  gyro_bias: [1, 2]\n", "imu.gyro_bias", "expects tuple[float, float, float]", "[1, 2]"),
    ("mode: sometimes\n", "mode", "expects one of ['live', 'offline']", "'sometimes'"),
    ("imu: 5\n", "imu", "expects ImuSection", "5"),
    ("name: [a]\n", "name", "expects str", "['a']"),
])
def test_wrong_types_name_file_and_path(tmp_path, text, field_path, expected, got):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(RunConfig, path)
    message = str(info.value)
    assert message.startswith(f"{path}: field '{field_path}' {expected}"), message
    assert message.endswith(f"got {got}"), message


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"config file not found: .*nope\.yaml"):
        load_config(RunConfig, tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match=r"list\.yaml: the top level must be a mapping"):
        load_config(RunConfig, write(tmp_path, "- 1\n", "list.yaml"))
    with pytest.raises(ConfigError, match=r"broken\.yaml: not valid YAML"):
        load_config(RunConfig, write(tmp_path, "a: [1\n", "broken.yaml"))


def test_field_docs_and_inheritance():
    docs = field_docs(RunConfig)
    assert docs["frames"] == "How many frames to record."
    assert docs["imu"] == "The IMU.\n\nSecond paragraph of the doc."
    derived = field_docs(DerivedImu)
    assert derived == {"rate_hz": "Sample rate, Hz.", "port": "Serial port, relative for the test.",
                       "gyro_bias": "Gyro bias, rad/s.", "extra": "A new flag."}


def test_missing_field_docs():
    assert missing_field_docs(RunConfig) == []
    assert missing_field_docs(Outer) == ["Undocumented.forgotten"]
    assert missing_field_docs(CameraIntrinsics) == []
    assert missing_field_docs(Extrinsics) == []


def test_parse_cli_config_file_then_flags(tmp_path, capsys):
    path = write(tmp_path, "frames: 3\nimu:\n  rate_hz: 400\n  port: a/b\n")
    cfg = parse_cli(RunConfig, ["--config", str(path), "--imu.rate-hz", "50", "--camera.cx", "2.5"])
    assert cfg.frames == 3 and cfg.imu.port == Path("a/b")
    assert cfg.imu.rate_hz == 50.0 and cfg.camera.cx == 2.5 and cfg.camera.fx == 600.0
    assert parse_cli(RunConfig, []) == RunConfig()
    assert parse_cli(RunConfig, [f"--config={path}"]).frames == 3


def test_parse_cli_help_and_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        parse_cli(RunConfig, ["--help"], prog="record")
    assert exit_info.value.code == 0
    help_text = capsys.readouterr().out
    assert "How many frames to record." in help_text and "--config FILE.yaml" in help_text
    with pytest.raises(SystemExit) as exit_info:
        parse_cli(RunConfig, ["--config", str(write(tmp_path, "fx: 1\n"))])
    assert exit_info.value.code == 2
    assert "unknown field 'fx'" in capsys.readouterr().err


def test_save_is_independent_of_instance_identity(tmp_path):
    a, b = RunConfig(), RunConfig()
    assert config_to_yaml(a) == config_to_yaml(b)
    assert config_to_yaml(dataclasses.replace(a, frames=11)) != config_to_yaml(a)


def test_nan_is_refused_for_any_field_from_a_file_an_override_or_a_flag(tmp_path, capsys):
    """Issue 14 (9): `--fusion.delta-sim nan` was accepted and silently failed every threshold test."""
    from backend.pipeline import BuildConfig
    from shared.config import ConfigError, load_config, nan_fields, parse_cli

    assert nan_fields(BuildConfig()) == []
    with pytest.raises(ConfigError, match="fusion.delta_sim"):
        load_config(BuildConfig, write(tmp_path, "fusion:\n  delta_sim: .nan\n", "nan.yaml"))
    path = tmp_path / "c.yaml"
    path.write_text("relations:\n  support_gap_m: .nan\n")  # a field of the current provider (geometric)
    with pytest.raises(ConfigError, match="support_gap_m"):
        load_config(BuildConfig, path)
    with pytest.raises(SystemExit):
        parse_cli(BuildConfig, ["--fusion.delta-sim", "nan"], prog="rag3dsg build")
    assert "NaN is not a value for --fusion.delta-sim" in capsys.readouterr().err


def test_config_error_is_a_user_error_and_a_value_error():
    assert issubclass(ConfigError, UserError) and issubclass(ConfigError, ValueError)


def test_parse_cli_required_field_from_a_flag_or_the_file(tmp_path, capsys):
    assert parse_cli(NeedsRobot, ["--robot", "scout"]) == NeedsRobot("scout")
    assert parse_cli(NeedsRobot, ["--config", str(write(tmp_path, "robot: r2\n"))]) == NeedsRobot("r2")
    with pytest.raises(SystemExit) as exit_info:
        parse_cli(NeedsRobot, ["--frames", "2"], prog="needs")
    assert exit_info.value.code == 2 and "--robot" in capsys.readouterr().err


def test_parse_cli_positional_fields(tmp_path, capsys):
    assert parse_cli(Job, ["in"]) == Job(Path("in"))
    assert parse_cli(Job, ["in", "there", "--retries", "2"]) == Job(Path("in"), Path("there"), 2)
    # the file gives the required positional, so it may be left out; one given still overrides it
    path = write(tmp_path, "source: from_file\nretries: 1\n", "job.yaml")
    assert parse_cli(Job, ["--config", str(path)]) == Job(Path("from_file"), retries=1)
    assert parse_cli(Job, ["--config", str(path), "mine"]) == Job(Path("mine"), retries=1)
    with pytest.raises(SystemExit) as exit_info:
        parse_cli(Job, ["--help"], prog="job")
    assert exit_info.value.code == 0
    usage = capsys.readouterr().out.splitlines()[0]
    assert usage.startswith("usage: job ") and "SOURCE TARGET" in usage and "--source" not in usage, usage
    with pytest.raises(SystemExit) as exit_info:
        parse_cli(Job, [], prog="job")
    assert exit_info.value.code == 2 and "SOURCE" in capsys.readouterr().err


def test_parse_cli_reports_a_failed_check_as_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        parse_cli(Job, ["in", "--retries", "-1"], prog="job")
    assert exit_info.value.code == 2 and "retries must be >= 0, got -1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:  # the same check, on a value from the file
        parse_cli(Job, ["--config", str(write(tmp_path, "source: a\nretries: -3\n", "bad.yaml"))], prog="job")
    assert exit_info.value.code == 2 and "bad.yaml" in capsys.readouterr().err
