"""Helpers for tests that open real Zenoh sessions on loopback (no multicast, explicit ports)."""

from __future__ import annotations

import socket
import time

from shared.zenoh_session import ZenohConfig


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> ZenohConfig:
    return ZenohConfig(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)


def connecting(port: int) -> ZenohConfig:
    return ZenohConfig(mode="peer", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)


def wait_until(condition, timeout_s: float = 5.0, interval_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(interval_s)
    return condition()


def queryable_reachable(session, key_expr: str, timeout_s: float = 10.0) -> bool:
    """Whether a queryable on `key_expr` becomes reachable from `session` within the timeout: an
    agent's session being open does not mean its queryable's declaration has reached this one."""
    querier = session.declare_querier(key_expr)
    try:
        return wait_until(lambda: querier.matching_status.matching, timeout_s)
    finally:
        querier.undeclare()
