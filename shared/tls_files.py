"""Checking a node's TLS files before Zenoh opens a session, so a bad one is one clear line.

Zenoh itself only says "Unable to connect" (or fails deep in rustls) when a certificate is
missing, expired, from another CA or does not match its key; these checks name the file and the
problem first. Needs Python's `cryptography` (imported here, when TLS is configured).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

from shared.errors import ConfigError


@dataclass
class TlsConfig:
    """Mutual TLS for a Zenoh link: paths to PEM files (never the secrets themselves). Off when root_ca is empty."""

    root_ca: str = ""
    """The CA certificate that signed the router's and every node's certificate; empty = TLS off."""
    certificate: str = ""
    """This node's certificate (CN <role>:<name>, made by deploy/server/make_certs.py)."""
    private_key: str = ""
    """This node's private key (mode 600)."""

    @property
    def enabled(self) -> bool:
        return bool(self.root_ca)


def _load_cert(path: str, what: str):
    from cryptography import x509

    file = Path(path)
    if not file.is_file():
        raise ConfigError(f"TLS {what} {path} does not exist")
    try:
        return x509.load_pem_x509_certificate(file.read_bytes())
    except ValueError as exc:
        raise ConfigError(f"TLS {what} {path} is not a PEM certificate: {exc}") from None


def _check_dates(cert, path: str, what: str, now: dt.datetime) -> None:
    if now > cert.not_valid_after_utc:
        raise ConfigError(f"TLS {what} {path} expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    if now < cert.not_valid_before_utc:
        raise ConfigError(f"TLS {what} {path} is not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (check the clock)")


def check_tls_files(tls: TlsConfig, now: dt.datetime | None = None) -> None:
    """Raise ConfigError naming the file when a TLS file is missing, unreadable, expired, not from
    the CA or not the certificate's key; does nothing when TLS is off."""
    if not tls.enabled:
        return
    if not tls.certificate or not tls.private_key:
        raise ConfigError("TLS needs certificate and private_key as well as root_ca (mutual TLS)")
    try:
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric import ec, padding, rsa
    except ImportError:
        raise ImportError("TLS checks need Python's cryptography: pip install cryptography") from None
    now = now or dt.datetime.now(dt.timezone.utc)
    ca = _load_cert(tls.root_ca, "root_ca", )
    _check_dates(ca, tls.root_ca, "root_ca", now)
    cert = _load_cert(tls.certificate, "certificate")
    _check_dates(cert, tls.certificate, "certificate", now)
    key_file = Path(tls.private_key)
    if not key_file.is_file():
        raise ConfigError(f"TLS private_key {tls.private_key} does not exist")
    try:
        key = serialization.load_pem_private_key(key_file.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"TLS private_key {tls.private_key} is not an unencrypted PEM key: {exc}") from None
    if key.public_key().public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo) != \
            cert.public_key().public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo):
        raise ConfigError(f"TLS private_key {tls.private_key} does not match certificate {tls.certificate}")
    try:
        ca_key = ca.public_key()
        if isinstance(ca_key, ec.EllipticCurvePublicKey):
            ca_key.verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
        elif isinstance(ca_key, rsa.RSAPublicKey):
            ca_key.verify(cert.signature, cert.tbs_certificate_bytes, padding.PKCS1v15(), cert.signature_hash_algorithm)
        else:
            raise ConfigError(f"TLS root_ca {tls.root_ca}: unsupported key type {type(ca_key).__name__}")
    except Exception as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"TLS certificate {tls.certificate} was not signed by root_ca {tls.root_ca}") from None


def tls_json5(tls: TlsConfig) -> dict:
    """Zenoh 1.x `transport/link/tls` settings for mutual TLS with these files (same cert to listen and connect)."""
    return {"root_ca_certificate": tls.root_ca, "enable_mtls": True,
            "listen_certificate": tls.certificate, "listen_private_key": tls.private_key,
            "connect_certificate": tls.certificate, "connect_private_key": tls.private_key}
