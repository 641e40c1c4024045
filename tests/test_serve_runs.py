"""The runs folder of `rag3dsg serve` (backend/serve/runs.py) and its config: directory names,
runs an earlier service left active, runs that received nothing; on tiny hand-made folders."""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import sys

import pytest

from backend.serve.config import ServeConfig, check_robot_dir_name
from backend.serve.runs import describe_exit, new_run_dir, read_json, received_nothing, scan_runs, update_status
from shared.errors import ConfigError

START = dt.datetime(2026, 12, 24, 1, 2, 3, tzinfo=dt.timezone.utc)


def test_run_directories_are_named_by_robot_and_utc_start_and_never_reused(tmp_path):
    first = new_run_dir(tmp_path, "scout", START)
    assert first == tmp_path / "scout" / "2026-12-24T01-02-03Z"
    first.mkdir(parents=True)
    second = new_run_dir(tmp_path, "scout", START)
    assert second.name == "2026-12-24T01-02-03Z-2"
    second.mkdir()
    assert new_run_dir(tmp_path, "scout", START).name == "2026-12-24T01-02-03Z-3"


@pytest.mark.parametrize("name", ["..", ".hidden", "-x", "a/b", "a*"])
def test_a_robot_name_from_the_network_cannot_escape_the_runs_folder(name):
    with pytest.raises(ConfigError):
        check_robot_dir_name(name)


def test_ordinary_robot_names_are_kept():
    for name in ("scout", "scout-mini_2", "lab.3"):
        assert check_robot_dir_name(name) == name


def _dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def test_a_restarted_service_marks_what_its_predecessor_left_running(tmp_path):
    running = tmp_path / "scout" / "2026-12-24T01-02-03Z"
    done = tmp_path / "scout" / "2026-12-24T00-00-00Z"
    alive = tmp_path / "rover" / "2026-12-24T01-00-00Z"
    for path, state, pid, capture in ((running, "receiving", _dead_pid(), "00000000000000aa"),
                                      (done, "complete", _dead_pid(), "00000000000000bb"),
                                      (alive, "building", subprocess.os.getpid(), "00000000000000cc")):
        path.mkdir(parents=True)
        (path / "status.json").write_text(json.dumps({"state": state, "pid": pid, "capture": capture}))
    past = scan_runs(tmp_path)
    assert past.interrupted == [running]
    assert read_json(running / "status.json")["state"] == "interrupted"
    assert "kept" in read_json(running / "status.json")["problem"]
    assert read_json(alive / "status.json")["state"] == "building"  # its process still runs: not ours to mark
    assert past.complete_captures == {"scout": {"00000000000000bb"}}


def test_only_a_run_that_kept_nothing_counts_as_empty(tmp_path):
    (tmp_path / "stream.json").write_text(json.dumps({"kept_messages": 0, "delivered": 0}))
    assert received_nothing(tmp_path)
    (tmp_path / "stream.json").write_text(json.dumps({"kept_messages": 1, "delivered": 1}))
    assert not received_nothing(tmp_path)
    (tmp_path / "stream.json").unlink()
    assert not received_nothing(tmp_path)  # unknown: keep it


def test_update_status_keeps_what_the_run_wrote(tmp_path):
    (tmp_path / "status.json").write_text(json.dumps({"state": "receiving", "capture": "ab"}))
    record = update_status(tmp_path, state="failed", problem="killed")
    assert record["capture"] == "ab" and record["state"] == "failed" and "updated" in record
    assert read_json(tmp_path / "status.json") == record


def test_exit_codes_are_described_as_a_user_reads_them():
    assert describe_exit(-9) == "signal SIGKILL" and describe_exit(2) == "exit code 2"


def test_serve_config_checks(tmp_path):
    with pytest.raises(ConfigError, match="require_keys needs key_dir"):
        ServeConfig(require_keys=True)
    with pytest.raises(ConfigError, match="not a directory"):
        ServeConfig(key_dir=tmp_path / "none")
    with pytest.raises(ConfigError):
        ServeConfig(robots=[".."])
    (tmp_path / "scout.key").write_text("00" * 32)
    config = ServeConfig(key_dir=tmp_path)
    assert config.key_file("scout") == tmp_path / "scout.key" and config.key_file("rover") is None
    assert "out" not in config.build_fields() and "capture" not in config.build_fields()


def test_serve_refuses_a_missing_certificate_in_one_line(tmp_path):
    from backend.serve.service import Serve
    from shared.tls_files import TlsConfig

    config = ServeConfig(runs=tmp_path / "runs")
    config.source.zenoh.mode, config.source.zenoh.connect = "client", ["tls/localhost:7447"]
    config.source.zenoh.tls = TlsConfig(str(tmp_path / "ca.pem"), str(tmp_path / "cert.pem"), str(tmp_path / "key.pem"))
    with pytest.raises(ConfigError, match="ca.pem does not exist"):
        Serve(config).run()
