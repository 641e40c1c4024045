#!/usr/bin/env python3
"""Make a small certificate authority and the certificates of robots, operators and the backend.

    make_certs.py ca --out certs/ca
    make_certs.py issue robot scout --ca certs/ca --out certs/robot-scout
    make_certs.py issue backend server --ca certs/ca --out certs/backend-server --host server.lan

A certificate's common name is `<role>:<name>` (robot:scout), which the router's access control
matches (deploy/server/router.json5); its SANs name the same identity as a URI
(rag3dsg:robot:scout) plus localhost/127.0.0.1 and any --host, so TLS to the router verifies.
Keys are EC P-256 and written with mode 600; the CA lasts 10 years, the others 2.
Needs Python's `cryptography` (in the `backend` extra).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import re
import sys
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

ROLES = ("robot", "operator", "backend", "router")
CA_DAYS = 3650
LEAF_DAYS = 730
_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,62}$")  # also a Zenoh key chunk: rag3dsg/<name>/...


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # never world-readable, not even briefly
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _refuse_overwrite(*paths: Path) -> None:
    for path in paths:
        if path.exists():
            raise FileExistsError(f"{path} exists; refusing to overwrite a key or certificate (remove it first)")


def make_ca(out: Path, name: str = "rag3dsg CA", days: int = CA_DAYS) -> tuple[Path, Path]:
    """Write out/ca.pem and out/ca.key (a self-signed CA); returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = out / "ca.pem", out / "ca.key"
    _refuse_overwrite(cert_path, key_path)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    _write_key(key_path, key)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path


def issue(role: str, name: str, ca_dir: Path, out: Path, hosts: list[str] | None = None,
          days: int = LEAF_DAYS) -> tuple[Path, Path]:
    """Write out/cert.pem and out/key.pem for `role:name`, signed by the CA in ca_dir."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, not {role!r}")
    if not _NAME.match(name):
        raise ValueError(f"name {name!r} must be lower-case letters, digits, '-' or '_' (it is a Zenoh key chunk)")
    ca_cert = x509.load_pem_x509_certificate((ca_dir / "ca.pem").read_bytes())
    ca_key = serialization.load_pem_private_key((ca_dir / "ca.key").read_bytes(), password=None)
    out.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = out / "cert.pem", out / "key.pem"
    _refuse_overwrite(cert_path, key_path)
    key = ec.generate_private_key(ec.SECP256R1())
    sans: list[x509.GeneralName] = [x509.UniformResourceIdentifier(f"rag3dsg:{role}:{name}"),
                                    x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for host in hosts or []:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            sans.append(x509.DNSName(host))
    now = dt.datetime.now(dt.timezone.utc)
    not_after = min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{role}:{name}")]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            # Every node is both a TLS client and (the router, or a listening peer) a server.
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    _write_key(key_path, key)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="make_certs.py", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ca = sub.add_parser("ca", help="make a CA (ca.pem, ca.key) in --out")
    ca.add_argument("--out", type=Path, required=True)
    ca.add_argument("--days", type=int, default=CA_DAYS)
    leaf = sub.add_parser("issue", help="issue cert.pem and key.pem for a robot, operator, backend or router")
    leaf.add_argument("role", choices=ROLES)
    leaf.add_argument("name")
    leaf.add_argument("--ca", type=Path, required=True, help="the CA's directory (ca.pem, ca.key)")
    leaf.add_argument("--out", type=Path, required=True)
    leaf.add_argument("--host", action="append", default=[], help="extra DNS name or IP in the SANs (repeatable)")
    leaf.add_argument("--days", type=int, default=LEAF_DAYS)
    args = parser.parse_args(argv)
    try:
        if args.command == "ca":
            paths = make_ca(args.out, days=args.days)
        else:
            paths = issue(args.role, args.name, args.ca, args.out, args.host, days=args.days)
    except (OSError, ValueError) as exc:
        print(f"make_certs.py: {exc}", file=sys.stderr)
        return 2
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
