"""Opening Zenoh sessions from a typed config (the edge agent and the backend share it).

Zenoh is an optional dependency (extras `edge` and `backend`), imported when a session opens.
TLS and access control come with the deployment issue; `extra_json5` already lets a config
carry any other Zenoh setting (e.g. `{"transport/link/tls/root_ca_certificate": "\\"ca.pem\\""}`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Literal

from shared.errors import ConfigError
from shared.tls_files import TlsConfig, check_tls_files, tls_json5



@dataclass
class ZenohConfig:
    """How to reach the other side over Zenoh."""

    mode: Literal["peer", "client"] = "peer"
    """peer: talk directly on the LAN; client: go through a Zenoh router."""
    connect: list[str] = field(default_factory=list)
    """Endpoints to connect to, e.g. ["tcp/192.168.1.10:7447"] (a router in client mode)."""
    listen: list[str] = field(default_factory=list)
    """Endpoints to listen on, e.g. ["tcp/0.0.0.0:7447"]; empty lets Zenoh choose in peer mode."""
    multicast_scouting: bool = True
    """Discover peers on the LAN by multicast (turn off on networks that block it, and in tests)."""
    tls: TlsConfig = field(default_factory=TlsConfig)
    """Mutual TLS (paths to the CA, this node's certificate and key); off unless root_ca is set."""
    extra_json5: dict[str, str] = field(default_factory=dict)
    """Further Zenoh settings: key path -> JSON5 value text, applied last."""


def open_session(config: ZenohConfig):
    """A zenoh.Session for `config`; raises a clear error if the extra is missing or the config is invalid."""
    try:
        import zenoh
    except ImportError as exc:
        raise ImportError("Zenoh is not installed: pip install 'rag3dsg[edge]' (robot) or 'rag3dsg[backend]' (server)") from exc
    check_tls_files(config.tls)  # a missing, expired or mismatched file is one line, before Zenoh runs
    conf = zenoh.Config()
    settings = {
        "mode": json.dumps(config.mode),
        "connect/endpoints": json.dumps(list(config.connect)),
        "listen/endpoints": json.dumps(list(config.listen)),
        "scouting/multicast/enabled": json.dumps(bool(config.multicast_scouting)),
        **({"transport/link/tls": json.dumps(tls_json5(config.tls))} if config.tls.enabled else {}),
        **config.extra_json5,
    }
    for key, value in settings.items():
        if key == "listen/endpoints" and not config.listen:
            continue  # keep Zenoh's default listener
        try:
            conf.insert_json5(key, value)
        except Exception as exc:  # zenoh raises its own ZError type
            raise ConfigError(f"invalid Zenoh setting {key} = {value}: {exc}") from exc
    return zenoh.open(conf)
