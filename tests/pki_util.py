"""A small CA and certificates for TLS tests, made by deploy/server/make_certs.py's own functions."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from shared.tls_files import TlsConfig

REPO = Path(__file__).resolve().parents[1]


def make_certs_module():
    spec = importlib.util.spec_from_file_location("make_certs", REPO / "deploy/server/make_certs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_pki(root: Path, identities: list[tuple[str, str]]) -> Path:
    """ROOT/ca and ROOT/<role>-<name>/{cert,key}.pem for each identity."""
    make_certs = make_certs_module()
    make_certs.make_ca(root / "ca")
    for role, name in identities:
        make_certs.issue(role, name, root / "ca", root / f"{role}-{name}")
    return root


def tls(pki: Path, who: str) -> TlsConfig:
    return TlsConfig(root_ca=str(pki / "ca/ca.pem"), certificate=str(pki / who / "cert.pem"),
                     private_key=str(pki / who / "key.pem"))


def tls_flags(prefix: str, pki: Path, who: str) -> list[str]:
    t = tls(pki, who)
    return [f"--{prefix}.tls.root-ca", t.root_ca, f"--{prefix}.tls.certificate", t.certificate,
            f"--{prefix}.tls.private-key", t.private_key]
