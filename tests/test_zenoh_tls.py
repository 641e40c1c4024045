"""Mutual TLS and access control through a real Zenoh router on loopback (deploy/server/router.json5).

Certificates are made by deploy/server/make_certs.py's functions in a tmp dir; the router runs in
this process (backend/router.py) with the repository's router.json5, its TLS paths and listen
endpoint overridden. "Nothing arrives" is checked by a sentinel that the same sender puts on an
allowed key afterwards: once the sentinel has arrived, the denied message would have too.
"""

from __future__ import annotations

import datetime as dt
import json
import stat
import time
from pathlib import Path

import pytest

pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

from backend.router import RouterConfig, open_router  # noqa: E402
from shared.errors import ConfigError  # noqa: E402
from shared.tls_files import TlsConfig, check_tls_files  # noqa: E402
from shared.zenoh_session import ZenohConfig, open_session  # noqa: E402
from tests.pki_util import REPO, make_certs_module  # noqa: E402
from tests.pki_util import tls as _tls  # noqa: E402
from tests.zenoh_util import free_tcp_port, wait_until  # noqa: E402

make_certs = make_certs_module()

IDENTITIES = [("router", "main"), ("robot", "scout"), ("robot", "rover"), ("backend", "server"), ("operator", "alice")]


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pki")
    make_certs.make_ca(root / "ca")
    for role, name in IDENTITIES:
        make_certs.issue(role, name, root / "ca", root / f"{role}-{name}")
    make_certs.make_ca(root / "other-ca")
    make_certs.issue("robot", "scout", root / "other-ca", root / "impostor")
    return root


def test_certificates_name_the_role_and_keys_are_private(pki):
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((pki / "robot-scout/cert.pem").read_bytes())
    assert cert.subject.rfc4514_string() == "CN=robot:scout"
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "rag3dsg:robot:scout" in sans.get_values_for_type(x509.UniformResourceIdentifier)
    assert "localhost" in sans.get_values_for_type(x509.DNSName)
    assert stat.S_IMODE((pki / "robot-scout/key.pem").stat().st_mode) == 0o600
    assert stat.S_IMODE((pki / "ca/ca.key").stat().st_mode) == 0o600
    with pytest.raises(FileExistsError):
        make_certs.issue("robot", "scout", pki / "ca", pki / "robot-scout")
    with pytest.raises(ValueError, match="role"):
        make_certs.issue("admin", "x", pki / "ca", pki / "admin-x")
    with pytest.raises(ValueError, match="Zenoh key chunk"):
        make_certs.issue("robot", "a/b", pki / "ca", pki / "bad")


def test_tls_file_checks_name_the_problem(pki):
    check_tls_files(_tls(pki, "robot-scout"))
    check_tls_files(TlsConfig())  # off
    missing = _tls(pki, "robot-scout")
    missing.certificate = str(pki / "nope.pem")
    with pytest.raises(ConfigError, match="certificate .*nope.pem does not exist"):
        check_tls_files(missing)
    mismatched = _tls(pki, "robot-scout")
    mismatched.private_key = str(pki / "robot-rover/key.pem")
    with pytest.raises(ConfigError, match="does not match certificate"):
        check_tls_files(mismatched)
    with pytest.raises(ConfigError, match="not signed by root_ca"):
        check_tls_files(_tls(pki, "impostor"))
    later = dt.datetime.now(dt.timezone.utc) + dt.timedelta(days=make_certs.LEAF_DAYS + 1)
    with pytest.raises(ConfigError, match="expired"):
        check_tls_files(_tls(pki, "robot-scout"), now=later)
    with pytest.raises(ConfigError, match="needs certificate and private_key"):
        check_tls_files(TlsConfig(root_ca=str(pki / "ca/ca.pem")))


def test_open_session_refuses_a_missing_certificate_before_zenoh_runs(pki):
    tls = _tls(pki, "robot-scout")
    tls.private_key = str(pki / "gone.key")
    with pytest.raises(ConfigError, match="private_key .*gone.key does not exist"):
        open_session(ZenohConfig(mode="client", connect=["tls/localhost:1"], multicast_scouting=False, tls=tls))


def test_router_refuses_missing_files(pki, tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        open_router(RouterConfig(zenoh_config=str(tmp_path / "none.json5")))
    bad = _tls(pki, "router-main")
    bad.certificate = str(pki / "robot-scout/cert.pem")
    with pytest.raises(ConfigError, match="does not match"):
        open_router(RouterConfig(zenoh_config=str(REPO / "deploy/server/router.json5"), tls=bad))


@pytest.fixture(scope="module")
def router(pki):
    endpoint = f"tls/localhost:{free_tcp_port()}"
    session = open_router(RouterConfig(zenoh_config=str(REPO / "deploy/server/router.json5"),
                                       listen=[endpoint], tls=_tls(pki, "router-main")))
    yield endpoint
    session.close()


def _client(endpoint: str, tls: TlsConfig | None = None, extra: dict[str, str] | None = None):
    return open_session(ZenohConfig(mode="client", connect=[endpoint], multicast_scouting=False,
                                    tls=tls or TlsConfig(), extra_json5=extra or {}))


class _Inbox:
    def __init__(self, session, key_expr: str):
        self.samples: list[tuple[str, bytes]] = []
        self.subscriber = session.declare_subscriber(key_expr, lambda s: self.samples.append((str(s.key_expr), s.payload.to_bytes())))

    def wait_for(self, payload: bytes, timeout: float = 5.0) -> list[tuple[str, bytes]]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and payload not in [p for _, p in self.samples]:
            time.sleep(0.02)
        assert payload in [p for _, p in self.samples], f"{payload!r} never arrived; got {self.samples}"
        return list(self.samples)


def _settle() -> None:
    time.sleep(0.3)  # let the router propagate the subscriber's declaration


def test_router_acl_by_certificate_common_name(pki, router):
    backend = _client(router, _tls(pki, "backend-server"))
    scout = _client(router, _tls(pki, "robot-scout"))
    operator = _client(router, _tls(pki, "operator-alice"))
    try:
        data = _Inbox(backend, "rag3dsg/**")
        commands = _Inbox(scout, "rag3dsg/scout/cmd_vel")
        _settle()
        # A robot streams under its own name; on another robot's key, or on its own cmd_vel, the router drops it.
        scout.put("rag3dsg/rover/camera/color", b"scout-on-rover")
        scout.put("rag3dsg/rover/cmd_vel", b"scout-drives-rover")
        scout.put("rag3dsg/scout/cmd_vel", b"scout-drives-itself")
        scout.put("rag3dsg/scout/camera/color", b"scout-frame")
        seen = data.wait_for(b"scout-frame")
        assert ("rag3dsg/scout/camera/color", b"scout-frame") in seen
        assert not {b"scout-on-rover", b"scout-drives-rover", b"scout-drives-itself"} & {p for _, p in seen}
        # The backend may not drive; an operator may (both reach the robot's cmd_vel subscriber only through the router).
        backend.put("rag3dsg/scout/cmd_vel", b"backend-drives")
        operator.put("rag3dsg/scout/cmd_vel", b"operator-drives")
        got = commands.wait_for(b"operator-drives")
        assert b"backend-drives" not in [p for _, p in got]
        # The backend's own subscriber sees the operator's command too (it may follow everything).
        assert b"operator-drives" in [p for _, p in data.wait_for(b"operator-drives")]
    finally:
        for session in (operator, scout, backend):
            session.close()


def test_router_refuses_clients_without_a_certificate_from_its_ca(pki, router):
    ca_only = {"transport/link/tls": json.dumps({"root_ca_certificate": str(pki / "ca/ca.pem")})}
    impostor = {"transport/link/tls": json.dumps({
        "root_ca_certificate": str(pki / "ca/ca.pem"),  # trusts the router, but its own cert is from another CA
        "connect_certificate": str(pki / "impostor/cert.pem"), "connect_private_key": str(pki / "impostor/key.pem")})}
    # What Zenoh 1.10 does: the TLS handshake fails and open fails (client mode gives up at once).
    for name, extra in (("no tls config", {}), ("CA but no certificate", ca_only), ("certificate from another CA", impostor)):
        with pytest.raises(Exception, match="Unable to connect"):
            _client(router, extra=extra).close()
    # The impostor refused by our own check before Zenoh, naming the file.
    with pytest.raises(ConfigError, match="not signed by root_ca"):
        _client(router, _tls(pki, "impostor"))


def test_router_carries_backfill_end_and_presence_on_the_robots_control_keys(pki, router):
    import zenoh

    backend = _client(router, _tls(pki, "backend-server"))
    scout = _client(router, _tls(pki, "robot-scout"))
    rover = _client(router, _tls(pki, "robot-rover"))  # a valid certificate, but no rules for it in router.json5
    try:
        ends = _Inbox(backend, "rag3dsg/*/@end")
        alive: list[str] = []
        presence = backend.liveliness().declare_subscriber("rag3dsg/*/@alive", lambda s: alive.append(str(s.key_expr)))

        def answer(who: bytes):
            return lambda query: query.reply("rag3dsg/scout/camera/color", who)

        queryables = [scout.declare_queryable("rag3dsg/scout/@backfill", answer(b"from-scout")),
                      rover.declare_queryable("rag3dsg/scout/@backfill", answer(b"from-rover"))]
        _settle()
        token = scout.liveliness().declare_token("rag3dsg/scout/@alive")
        rover.put("rag3dsg/scout/@end", b"rover-ends-scout")
        scout.put("rag3dsg/scout/@end", b"scout-end")
        assert b"rover-ends-scout" not in [p for _, p in ends.wait_for(b"scout-end")]
        replies = backend.get("rag3dsg/scout/@backfill", accept_replies=zenoh.ReplyKeyExpr.ANY,
                              consolidation=zenoh.ConsolidationMode.NONE, timeout=2.0)
        assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [b"from-scout"]
        assert "rag3dsg/scout/@alive" in alive
        token.undeclare()
        presence.undeclare()
        for queryable in queryables:
            queryable.undeclare()
    finally:
        for session in (rover, scout, backend):
            session.close()


def _without_nulls(value):
    if isinstance(value, dict):
        return {k: _without_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_nulls(v) for v in value]
    return value


def test_the_files_access_control_is_the_generated_one_for_its_names():
    import zenoh

    from backend.router_acl import access_control

    in_file = json.loads(zenoh.Config.from_file(str(REPO / "deploy/server/router.json5")).get_json("access_control"))
    assert _without_nulls(in_file) == access_control(["scout"], ["server"], ["alice"])
    with pytest.raises(ConfigError, match="named twice"):
        access_control(["scout", "scout"], [], [])
    with pytest.raises(ConfigError, match="':'"):
        access_control([], ["a:b"], [])


@pytest.fixture(scope="module")
def two_robot_router(pki):
    endpoint = f"tls/localhost:{free_tcp_port()}"
    session = open_router(RouterConfig(zenoh_config=str(REPO / "deploy/server/router.json5"), listen=[endpoint],
                                       tls=_tls(pki, "router-main"), robots=["scout", "rover"], backends=["server"],
                                       operators=["alice"]))
    yield endpoint
    session.close()


def test_generated_access_control_keeps_each_robot_to_its_own_keys(pki, two_robot_router):
    backend = _client(two_robot_router, _tls(pki, "backend-server"))
    scout = _client(two_robot_router, _tls(pki, "robot-scout"))
    rover = _client(two_robot_router, _tls(pki, "robot-rover"))
    operator = _client(two_robot_router, _tls(pki, "operator-alice"))
    try:
        data = _Inbox(backend, "rag3dsg/rover/**")  # per robot, as ZenohLiveSource subscribes
        scout_data = _Inbox(backend, "rag3dsg/scout/**")
        rover_commands = _Inbox(rover, "rag3dsg/rover/cmd_vel")
        # A declared publisher sends only once it hears of a subscriber: the robot must be told of the backend's.
        publisher = rover.declare_publisher("rag3dsg/rover/imu/data")
        assert wait_until(lambda: publisher.matching_status.matching), "the robot never learnt of the backend's subscriber"
        rover.put("rag3dsg/scout/imu/data", b"rover-as-scout")
        scout.put("rag3dsg/rover/imu/data", b"scout-as-rover")
        publisher.put(b"rover-own")
        scout.put("rag3dsg/scout/imu/data", b"scout-own")
        seen = {p for _, p in data.wait_for(b"rover-own")} | {p for _, p in scout_data.wait_for(b"scout-own")}
        assert not {b"rover-as-scout", b"scout-as-rover"} & seen
        backend.put("rag3dsg/rover/cmd_vel", b"backend-drives")
        scout.put("rag3dsg/rover/cmd_vel", b"scout-drives-rover")
        operator.put("rag3dsg/rover/cmd_vel", b"operator-drives")
        got = {p for _, p in rover_commands.wait_for(b"operator-drives")}
        assert not {b"backend-drives", b"scout-drives-rover"} & got
        publisher.undeclare()
    finally:
        for session in (operator, rover, scout, backend):
            session.close()


def test_the_agent_refuses_bad_tls_files_or_key_before_any_capture_exists(pki, tmp_path):
    from edge_agent.config import AgentConfig
    from edge_agent.run import run_agent
    from shared.errors import InputError

    def agent(**stream) -> AgentConfig:
        config = AgentConfig()
        config.sim.scene, config.sim.seconds = "office", 1.0
        config.recorder.output_dir, config.health.console = tmp_path / "captures", False
        config.stream.enabled = True
        config.stream.zenoh = ZenohConfig(mode="client", connect=["tls/localhost:7447"], multicast_scouting=False,
                                          tls=stream.get("tls", TlsConfig()))
        config.stream.key_file = stream.get("key_file", "")
        return config

    with pytest.raises(ConfigError, match="not signed by root_ca"):
        run_agent(agent(tls=_tls(pki, "impostor")))
    mismatched = _tls(pki, "robot-scout")
    mismatched.private_key = str(pki / "robot-rover/key.pem")
    with pytest.raises(ConfigError, match="does not match"):
        run_agent(agent(tls=mismatched))
    with pytest.raises(InputError, match="cannot be read"):
        run_agent(agent(key_file=str(tmp_path / "none.key")))
    assert not (tmp_path / "captures").exists()
