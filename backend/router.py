"""`rag3dsg router`: a Zenoh router (mutual TLS, access control) from a Zenoh JSON5 file, no zenohd needed.

The file (deploy/server/router.json5) holds the TLS and access-control settings; this module
forces router mode, lets flags override the listen endpoints and the TLS files, and checks the
router's own TLS files with shared/tls_files.py before Zenoh opens, so a missing, expired or
mismatched certificate is one line rather than a rustls error. With `robots` (and `backends`,
`operators`) named, the file's access control is replaced by rules for exactly those names
(backend/router_acl.py); `print_config` writes the resulting Zenoh config for zenohd.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from backend.router_acl import access_control
from shared.errors import ConfigError
from shared.tls_files import TlsConfig, check_tls_files


@dataclass
class RouterConfig:
    """A Zenoh router for the robots, the backend and the operators."""

    zenoh_config: str = "deploy/server/router.json5"
    """The Zenoh JSON5 file (`rag3dsg router --config FILE.json5` names it too)."""
    listen: list[str] = field(default_factory=list)
    """Listen endpoints replacing the file's, e.g. ["tls/0.0.0.0:7447"]; empty keeps the file's."""
    tls: TlsConfig = field(default_factory=TlsConfig)
    """The router's CA, certificate and key, replacing the file's paths when root_ca is set."""
    robots: list[str] = field(default_factory=list)
    """Robot names to admit (each may stream only under rag3dsg/<name>/); with any of robots,
    backends, operators given, the access control is generated for them, replacing the file's."""
    backends: list[str] = field(default_factory=list)
    """Backend names (certificate common name backend:<name>) that may follow every robot."""
    operators: list[str] = field(default_factory=list)
    """Operator names (operator:<name>) that may drive the robots (put cmd_vel, query the gate)."""
    print_config: bool = False
    """Print the resolved Zenoh config as JSON (for `zenohd -c`) and exit instead of running."""

    @property
    def generates_acl(self) -> bool:
        return bool(self.robots or self.backends or self.operators)


def _tls_from_zenoh(conf) -> TlsConfig:
    def get(key: str) -> str:
        value = json.loads(conf.get_json(f"transport/link/tls/{key}"))
        return value or ""
    return TlsConfig(root_ca=get("root_ca_certificate"), certificate=get("listen_certificate"),
                     private_key=get("listen_private_key"))


def router_zenoh_config(config: RouterConfig, check_files: bool = True):
    """The zenoh.Config for `config`, its TLS files checked (unless not `check_files`); ConfigError
    naming the problem otherwise."""
    import zenoh

    path = Path(config.zenoh_config)
    if not path.is_file():
        raise ConfigError(f"Zenoh router config {path} does not exist")
    try:
        conf = zenoh.Config.from_file(str(path))
        conf.insert_json5("mode", '"router"')
        if config.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
        if config.tls.enabled:
            conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(config.tls.root_ca))
            conf.insert_json5("transport/link/tls/listen_certificate", json.dumps(config.tls.certificate))
            conf.insert_json5("transport/link/tls/listen_private_key", json.dumps(config.tls.private_key))
        if config.generates_acl:
            acl = access_control(config.robots, config.backends, config.operators)
            conf.insert_json5("access_control", json.dumps(acl))
    except ConfigError:
        raise
    except Exception as exc:  # zenoh raises its own ZError type
        raise ConfigError(f"invalid Zenoh router config {path}: {exc}") from None
    tls = _tls_from_zenoh(conf)
    if tls.enabled and check_files:
        check_tls_files(tls)
    return conf


def open_router(config: RouterConfig):
    """An open zenoh.Session in router mode (close it to stop the router)."""
    import zenoh

    conf = router_zenoh_config(config)
    try:
        return zenoh.open(conf)
    except Exception as exc:
        raise ConfigError(f"the Zenoh router did not start ({config.zenoh_config}): {exc}") from None


def run_router(config: RouterConfig, stop: Optional[threading.Event] = None) -> None:
    """Run the router until Ctrl-C (or `stop` is set)."""
    session = open_router(config)
    try:
        conf_listen = list(config.listen) or "the file's listen endpoints"
        admits = (f"access control for robots {config.robots or 'none'}, backends {config.backends or 'none'}, "
                  f"operators {config.operators or 'none'}" if config.generates_acl else "the file's access control")
        print(f"rag3dsg router: running ({config.zenoh_config}, {conf_listen}, {admits}); Ctrl-C stops it", flush=True)
        waiter = stop or threading.Event()
        try:
            while not waiter.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
    finally:
        session.close()
