"""A scripted teleop operator for tests: a loopback Zenoh session that claims the robot's lease
over @teleop and publishes Twists on its cmd_vel key at 20 Hz, speaking shared/teleop.py's
contract directly (what `rag3dsg teleop` sends, without a keyboard)."""

from __future__ import annotations

import time

from shared.teleop import TeleopReply, TeleopRequest, cmd_vel_key, encode_twist, teleop_key
from shared.zenoh_session import open_session
from tests.zenoh_util import connecting


class ScriptedOperator:
    """One operator session on `robot`, reaching the robot's gate listening on loopback `port`."""

    def __init__(self, port: int, robot: str, session_id: str = "script/1") -> None:
        self.robot, self.session_id = robot, session_id
        self.session = open_session(connecting(port))
        self._publisher = self.session.declare_publisher(cmd_vel_key(robot))

    def request(self, op: str, timeout_s: float = 1.0) -> TeleopReply | None:
        for answer in self.session.get(teleop_key(self.robot), payload=TeleopRequest(op, self.session_id).to_json(),
                                       timeout=timeout_s):
            if answer.ok is not None:
                return TeleopReply.from_json(answer.ok.payload.to_bytes())
        return None

    def claim(self, timeout_s: float = 20.0) -> TeleopReply:
        """Claim until the gate grants it and the base drives (discovery, and a base not yet in
        CAN mode, take a moment); the lease is kept by the commands that follow."""
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self.request("claim")
            if reply is not None and reply.ok and reply.base == "ok":
                return reply
            if time.monotonic() > deadline:
                raise AssertionError(f"the gate did not grant the claim within {timeout_s} s: {reply}")
            time.sleep(0.1)

    def drive(self, linear_mps: float, angular_rps: float, seconds: float, rate_hz: float = 20.0) -> None:
        """Publish one Twist every 1/rate_hz for `seconds` (the client's hold model)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._publisher.put(encode_twist(linear_mps, angular_rps), attachment=self.session_id.encode())
            time.sleep(1.0 / rate_hz)

    def close(self) -> None:
        self.drive(0.0, 0.0, 0.15)
        self.request("release")
        self.session.close()
