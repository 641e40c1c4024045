"""Both command lines: dispatch, help text from config docstrings, input errors as one line."""

from __future__ import annotations

import subprocess
import sys

import pytest

from backend.cli import main as rag3dsg
from edge_agent.cli import main as edge_agent


def test_rag3dsg_lists_its_commands(capsys):
    assert rag3dsg(["--help"]) == 0
    out = capsys.readouterr().out
    assert "sim" in out and "demo" in out


def test_unknown_command_is_a_usage_error(capsys):
    assert rag3dsg(["fly"]) == 2
    assert "unknown command 'fly'" in capsys.readouterr().err
    assert edge_agent(["fly"]) == 2


def test_sim_help_shows_the_config_docstrings():
    result = subprocess.run([sys.executable, "-m", "backend.cli", "sim", "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    assert "Seed of everything random in the run" in result.stdout
    assert "--imu.rate-hz" in result.stdout


def test_edge_agent_topics_prints_the_contract(capsys):
    assert edge_agent(["topics", "--robot", "scout7"]) == 0
    out = capsys.readouterr().out
    assert "rag3dsg/scout7/imu/data" in out and "sensor_msgs/msg/Imu" in out


@pytest.mark.parametrize("bad", ["a/b", "robot*", ""])
def test_edge_agent_rejects_a_robot_name_that_is_not_one_key_chunk(bad, capsys):
    assert edge_agent(["topics", "--robot", bad]) == 2
    assert "robot name" in capsys.readouterr().err


def test_the_robot_config_in_deploy_loads_and_is_complete():
    from pathlib import Path

    from edge_agent.config import AgentConfig
    from shared.config import config_to_dict, load_config

    path = Path(__file__).resolve().parents[1] / "deploy" / "jetson" / "agent.yaml"
    loaded = load_config(AgentConfig, path)
    loaded.validate()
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
