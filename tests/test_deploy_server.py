"""The server's set-up (deploy/server/): setup.sh in dry-run and into a --root, its units, the
configs it writes, and the robot's configure step; then the deployment walkthrough itself
(deploy/README.md) on loopback: the files both setup scripts installed, with the certificates and
the stream key copied as the walkthrough copies them, start the router, the service and a
(simulated) robot, and the robot's capture arrives whole and becomes a graph."""

from __future__ import annotations

import hashlib
import io
import json
import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from backend.router import RouterConfig
from backend.serve.config import ServeConfig
from edge_agent.config import AgentConfig
from shared.config import load_config
from shared.tls_files import TlsConfig, check_tls_files
from tests.test_deploy_jetson import parse_ini

REPO = Path(__file__).resolve().parents[1]
SERVER = REPO / "deploy/server"
SETUP = SERVER / "setup.sh"
JETSON_SETUP = REPO / "deploy/jetson/setup.sh"
NAMES = ("--host", "server.lan", "--robot", "scout", "--robot", "rover", "--operator", "alice")


def setup(*args: str, script: Path = SETUP) -> subprocess.CompletedProcess:
    done = subprocess.run(["bash", str(script), *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done


def tree_hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def install_server(root: Path) -> subprocess.CompletedProcess:
    return setup("--root", str(root), "--no-install", "--no-systemctl", "--python", sys.executable, *NAMES)


def rooted(text: str, root: Path) -> str:
    return text.replace("/srv/rag3dsg", f"{root}/srv/rag3dsg").replace("/etc/rag3dsg", f"{root}/etc/rag3dsg")


def test_setup_dry_run_twice_prints_every_action_and_changes_nothing(tmp_path):
    first = setup("--dry-run", "--root", str(tmp_path), *NAMES)
    second = setup("--dry-run", "--root", str(tmp_path), *NAMES)
    assert list(tmp_path.iterdir()) == [] and first.stdout == second.stdout
    for action in ("pip install", "[backend,models]", "make_certs.py ca", "issue router main", "--host server.lan",
                   "issue robot scout", "issue robot rover", "issue operator alice", "rag3dsg-serve.service",
                   "systemctl enable rag3dsg-router rag3dsg-serve"):
        assert action in first.stdout, action


def test_setup_installs_certificates_configs_and_units_and_a_second_run_changes_nothing(tmp_path):
    install_server(tmp_path)
    srv = tmp_path / "srv/rag3dsg"
    for who in ("router-main", "backend-server", "robot-scout", "robot-rover", "operator-alice"):
        check_tls_files(TlsConfig(str(srv / "certs/ca/ca.pem"), str(srv / f"certs/{who}/cert.pem"),
                                  str(srv / f"certs/{who}/key.pem")))
    router_yaml = tmp_path / "etc/rag3dsg/router.yaml"
    router = load_config(RouterConfig, router_yaml)
    assert (router.robots, router.backends, router.operators) == (["scout", "rover"], ["server"], ["alice"])
    assert router.zenoh_config == str(SERVER / "router.json5") and router.tls.certificate.endswith("router-main/cert.pem")
    (tmp_path / "serve.yaml").write_text(rooted((tmp_path / "etc/rag3dsg/serve.yaml").read_text(), tmp_path))
    serve = load_config(ServeConfig, tmp_path / "serve.yaml")
    assert serve.require_keys and serve.source.zenoh.mode == "client" and serve.source.zenoh.tls.enabled
    assert oct((tmp_path / "etc/rag3dsg/serve.env").stat().st_mode & 0o777) == "0o600"
    installed = tree_hashes(tmp_path)
    second = install_server(tmp_path)
    assert tree_hashes(tmp_path) == installed
    assert "+ install" not in second.stdout and "+ mkdir" not in second.stdout and "make_certs" not in second.stdout


@pytest.mark.parametrize("args, problem", [
    (("--robot", "scout"), "--host is required"),
    (("--host", "server.lan"), "at least one --robot"),
    (("--host", "server.lan", "--robot", "Scout"), "'Scout' is not a valid name"),
])
def test_setup_refuses_bad_options_in_one_line(tmp_path, args, problem):
    done = subprocess.run(["bash", str(SETUP), "--root", str(tmp_path), *args], capture_output=True, text=True)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and problem in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_the_serve_unit_stops_runs_before_systemd_kills_them():
    service = parse_ini(SERVER / "rag3dsg-serve.service")["Service"]
    assert service["KillSignal"] == ["SIGTERM"] and service["KillMode"] == ["mixed"]
    assert int(service["TimeoutStopSec"][0]) > ServeConfig().stop_timeout_s
    assert service["ExecStart"][0] == "/opt/rag3dsg/venv/bin/rag3dsg serve --config /etc/rag3dsg/serve.yaml"
    unit = parse_ini(SERVER / "rag3dsg-serve.service")["Unit"]
    assert "rag3dsg-router.service" in " ".join(unit["After"])


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
@pytest.mark.parametrize("name", ["rag3dsg-router.service", "rag3dsg-serve.service"])
def test_systemd_analyze_verifies_the_server_units(tmp_path, name):
    text = (SERVER / name).read_text().replace("/opt/rag3dsg/venv/bin/rag3dsg", shutil.which("true") or "/bin/true")
    (tmp_path / name).write_text(text)
    done = subprocess.run(["systemd-analyze", "verify", str(tmp_path / name)], capture_output=True, text=True)
    assert done.returncode == 0 and name not in done.stderr, done.stderr


def test_the_robot_setup_points_the_agent_at_the_router(tmp_path):
    setup("--root", str(tmp_path), "--no-install", "--no-systemctl", "--robot", "scout", "--router", "server.lan:7447",
          script=JETSON_SETUP)
    agent = load_config(AgentConfig, tmp_path / "etc/rag3dsg/agent.yaml")
    assert agent.robot == "scout" and agent.stream.enabled
    for zenoh in (agent.stream.zenoh, agent.teleop.zenoh):
        assert zenoh.mode == "client" and zenoh.connect == ["tls/server.lan:7447"] and not zenoh.multicast_scouting
        assert zenoh.tls == TlsConfig("/etc/rag3dsg/certs/ca.pem", "/etc/rag3dsg/certs/cert.pem", "/etc/rag3dsg/certs/key.pem")
    original = (REPO / "deploy/jetson/agent.yaml").read_text().splitlines()
    changed = (tmp_path / "etc/rag3dsg/agent.yaml").read_text().splitlines()
    assert len(original) == len(changed) and sum(a != b for a, b in zip(original, changed)) == 14  # robot, stream.enabled, 6 per session: nothing else
    done = subprocess.run([sys.executable, str(REPO / "deploy/jetson/configure_agent.py"), str(tmp_path / "x.yaml"),
                           "--robot", "scout", "--router", "server.lan"], capture_output=True, text=True)
    assert done.returncode == 2 and "HOST:PORT" in done.stderr


@pytest.mark.slow
def test_the_walkthrough_on_loopback_streams_a_robot_to_the_service(tmp_path):
    from backend.pipeline import BuildConfig
    from backend.router import open_router
    from backend.serve.service import Serve
    from shared.sim.pipeline import SimConfig, run_sim
    from tests.sim_util import simulated_build
    from tests.zenoh_util import free_tcp_port, wait_until

    server, robot = tmp_path / "server", tmp_path / "jetson"
    server.mkdir()
    robot.mkdir()
    install_server(server)
    setup("--root", str(robot), "--no-install", "--no-systemctl", "--robot", "scout", "--router", "server.lan:7447",
          script=JETSON_SETUP)
    # The walkthrough's copies: the robot's certificate to the robot, its stream key to the server.
    certs = robot / "etc/rag3dsg/certs"
    shutil.copy(server / "srv/rag3dsg/certs/ca/ca.pem", certs / "ca.pem")
    for name in ("cert.pem", "key.pem"):
        shutil.copy(server / "srv/rag3dsg/certs/robot-scout" / name, certs / name)
    shutil.copy(robot / "etc/rag3dsg/stream.key", server / "srv/rag3dsg/keys/scout.key")
    port = free_tcp_port()  # the files say 7447 and server.lan; here a free port on localhost
    router = load_config(RouterConfig, _rooted_copy(server / "etc/rag3dsg/router.yaml", server))
    router.listen = [f"tls/localhost:{port}"]
    serve = load_config(ServeConfig, _rooted_copy(server / "etc/rag3dsg/serve.yaml", server))
    serve.source.zenoh.connect = [f"tls/localhost:{port}"]
    serve.source.end_of_stream_timeout_s = 5.0
    run_sim(SimConfig(scene="office", seed=7, seconds=6.0, out=tmp_path / "sim"))
    serve.build, serve.world = simulated_build(BuildConfig(), frame_stride=5), tmp_path / "sim/world.json"
    agent_yaml = _rooted_copy(robot / "etc/rag3dsg/agent.yaml", robot)
    session = open_router(router)
    stop, said = threading.Event(), io.StringIO()
    service = threading.Thread(target=Serve(serve, stop, out=said).run, daemon=True)
    service.start()
    try:
        agent = subprocess.run(
            [sys.executable, "-m", "edge_agent.cli", "run", "--config", str(agent_yaml), "--sim.replay",
             str(tmp_path / "sim"), "--sim.realtime", "--out", str(tmp_path / "recorded"), "--health.no-console",
             "--stream.zenoh.connect", f"tls/localhost:{port}", "--stream.key-file",
             str(robot / "etc/rag3dsg/stream.key"), "--stream.backfill.linger-s", "15"],
            capture_output=True, text=True, timeout=120, cwd=REPO)
        assert agent.returncode == 0, agent.stderr[-3000:]
        runs = server / "srv/rag3dsg/runs"
        assert wait_until(lambda: (json.loads((runs / "serve.json").read_text()).get("finished")
                                   if (runs / "serve.json").exists() else None), 180), said.getvalue()
    finally:
        stop.set()
        service.join(120)
        session.close()
    (run,) = (runs / "scout").iterdir()
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "complete", said.getvalue()
    assert json.loads((run / "stream.json").read_text())["unauthenticated"] == 0
    assert json.loads((run / "graph.json").read_text())["nodes"]


def _rooted_copy(path: Path, root: Path) -> Path:
    copy = path.with_name(f"rooted-{path.name}")
    copy.write_text(rooted(path.read_text(), root))
    return copy


def walkthrough_commands() -> list[str]:
    """The command lines of deploy/README.md's walkthrough (continuations joined, comments cut)."""
    text = (REPO / "deploy/README.md").read_text()
    section = text[text.index("## From a blank"):text.index("## The robot (Jetson)")]
    lines, current = [], ""
    for line in section.splitlines():
        if not line.startswith("    "):
            continue
        current += line.strip()
        if current.endswith("\\"):
            current = current[:-1] + " "
            continue
        lines.append(current.split("  #")[0].strip())
        current = ""
    return lines


def test_every_command_of_the_walkthrough_runs_or_parses(tmp_path):
    """setup.sh lines run (--dry-run into an empty --root); rag3dsg and edge-agent lines name a
    subcommand that exists and only flags it has."""
    commands = walkthrough_commands()
    assert len(commands) >= 12
    checked = 0
    for command in commands:
        words = command.replace("sudo -u rag3dsg ", "").replace("sudo ", "").split()
        program = words[0].rsplit("/", 1)[-1]
        if program == "setup.sh":
            script = REPO / words[0].replace("/opt/rag3dsg/src/", "")
            root = tmp_path / f"root{checked}"
            done = subprocess.run(["bash", str(script), *words[1:], "--dry-run", "--root", str(root)],
                                  capture_output=True, text=True, timeout=60)
            assert done.returncode == 0, (command, done.stderr)
            checked += 1
        elif program in ("rag3dsg", "edge-agent"):
            done = subprocess.run([sys.executable, "-m", "backend.cli" if program == "rag3dsg" else "edge_agent.cli",
                                   words[1], "--help-all"], capture_output=True, text=True, timeout=60, cwd=REPO)
            assert done.returncode == 0, (command, done.stderr)
            for flag in (w.split("=")[0] for w in words[2:] if w.startswith("--")):
                assert flag in done.stdout, (command, flag)
            checked += 1
    assert checked >= 4  # both setup.sh lines, edge-agent doctor, rag3dsg view


def test_the_vlm_config_in_the_server_readme_loads(tmp_path):
    text = (SERVER / "README.md").read_text()
    block = text[text.index("```yaml\nbuild:") + len("```yaml\n"):]
    (tmp_path / "serve.yaml").write_text(block[:block.index("```")])
    config = load_config(ServeConfig, tmp_path / "serve.yaml")
    vlm = config.build.providers.vlm
    assert type(vlm).__name__ == "EndpointVlmConfig" and vlm.endpoint.model == "llava-hf/llava-1.5-7b-hf"
    assert vlm.endpoint.base_url == "http://localhost:8000/v1" and vlm.endpoint.api_key_env is None


def test_the_walkthroughs_copy_lines_work_with_ssh_replaced_by_a_local_shell(tmp_path):
    """Step 3 as written, with `ssh jetson` run as a local shell and both machines' folders under
    tmp_path (sudo, chown to rag3dsg dropped: no such user here)."""
    (tmp_path / "server").mkdir()
    (tmp_path / "jetson").mkdir()
    install_server(tmp_path / "server")
    setup("--root", str(tmp_path / "jetson"), "--no-install", "--no-systemctl", "--robot", "scout", "--router",
          "server.lan:7447", script=JETSON_SETUP)
    commands = walkthrough_commands()
    start = commands.index("cd /srv/rag3dsg/certs")
    lines = commands[start:start + 4]  # cd, the certificates to the robot, the key to the server, its mode
    assert "chmod 0600 /srv/rag3dsg/keys/scout.key" in lines[-1]
    script = "\n".join(lines)
    script = script.replace("ssh jetson  'sudo ", "bash -c '").replace("ssh jetson sudo ", "")
    script = re.sub(r"sudo chown \S+ \S+ && ", "", script.replace(" && sudo chown root:rag3dsg /etc/rag3dsg/certs/*", ""))
    script = script.replace("sudo ", "")
    script = script.replace("/srv/rag3dsg", f"{tmp_path}/server/srv/rag3dsg").replace(
        "/etc/rag3dsg", f"{tmp_path}/jetson/etc/rag3dsg")
    done = subprocess.run(["bash", "-euo", "pipefail", "-c", script], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, (script, done.stderr)
    certs = tmp_path / "jetson/etc/rag3dsg/certs"
    check_tls_files(TlsConfig(str(certs / "ca.pem"), str(certs / "cert.pem"), str(certs / "key.pem")))
    key = tmp_path / "server/srv/rag3dsg/keys/scout.key"
    assert key.read_bytes() == (tmp_path / "jetson/etc/rag3dsg/stream.key").read_bytes()
    assert oct(key.stat().st_mode & 0o777) == "0o600" and oct((certs / "key.pem").stat().st_mode & 0o777) == "0o640"


@pytest.mark.skipif(shutil.which("apt-cache") is None, reason="apt-cache not installed (not a Debian/Ubuntu machine)")
def test_the_packages_the_walkthrough_and_setup_scripts_install_exist():
    names = set()
    for text in [*walkthrough_commands(), SETUP.read_text(), JETSON_SETUP.read_text()]:
        for match in re.finditer(r"apt-get install -y((?: +[-a-z0-9.+]+)+)", text):
            names |= {w for w in match[1].split() if not w.startswith("-")}
    assert {"git", "python3-venv", "chrony", "can-utils", "libusb-1.0-0"} <= names
    done = subprocess.run(["apt-cache", "show", *sorted(names)], capture_output=True, text=True)
    missing = [n for n in sorted(names) if f"Package: {n}\n" not in done.stdout]
    if missing and "E: No packages found" in done.stderr and not done.stdout:
        pytest.skip("the apt lists are empty here (no apt-get update)")
    assert not missing, missing
