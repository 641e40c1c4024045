"""`rag3dsg teleop --robot NAME`: claim the robot, drive it, give it back.

`run_teleop` opens a Zenoh session, claims the robot's lease from its gate (asking again for
`connect_timeout_s` while discovery finds it; a robot held by someone else is a one-line
refusal that names them), then starts the lease keeper, the Twist streamer and, for a gamepad,
its reader, and hands the terminal to the keyboard loop until q. On the way out, whatever the
cause, the streamer sends its zeros, the lease is released and the terminal restored.
"""

from __future__ import annotations

import getpass
import os
import secrets
import socket
import sys
import time
from dataclasses import dataclass
from typing import Callable, Optional, TextIO

from backend.teleop.config import TeleopClientConfig
from backend.teleop.intent import MOTIONS, GamepadDrive, KeyDrive, SpeedSteps, Velocity
from backend.teleop.keyboard import run_keyboard
from backend.teleop.link import OperatorLink, TwistStreamer
from backend.teleop.status import RobotStatus, chassis_key_expr
from shared.errors import UserError
from shared.teleop import cmd_vel_key, teleop_key
from shared.zenoh_session import open_session

NOTICE_S = 3.0


def new_session_id(operator: str) -> str:
    """'<operator or user@host>/<8 random hex digits>': unique per run, readable in a refusal."""
    if not operator:
        try:
            operator = f"{getpass.getuser()}@{socket.gethostname()}"
        except Exception:  # no user name in a bare container
            operator = f"pid{os.getpid()}@{socket.gethostname()}"
    return f"{operator[:100]}/{secrets.token_hex(4)}"


@dataclass
class TeleopResult:
    """How a teleop session went."""

    session_id: str
    twists_sent: int
    estops: int


class Operator:
    """The keyboard's (and gamepad buttons') actions on the link, and the status line."""

    def __init__(self, config: TeleopClientConfig, link: OperatorLink, status: RobotStatus, speeds: SpeedSteps,
                 keys: KeyDrive, streamer: TwistStreamer, clock: Callable[[], float] = time.monotonic) -> None:
        self.config, self.link, self.status, self.speeds, self.keys = config, link, status, speeds, keys
        self.streamer, self.clock = streamer, clock
        self.estops = 0
        self._notice, self._notice_until = "", 0.0

    def notify(self, text: str) -> None:
        self._notice, self._notice_until = text, self.clock() + NOTICE_S

    def handle(self, action: str) -> bool:
        now = self.clock()
        if action == "quit":
            return False
        if action in MOTIONS:
            if self.link.estopped:
                self.notify("e-stop latched: press c to clear it")
            elif not self.link.holds_robot:
                self.notify("you do not hold the robot (yet): waiting for the lease")
            else:
                self.keys.press(action, now)
                self.streamer.kick()
        elif action == "stop":
            self.keys.stop()
            self.streamer.kick()
        elif action == "estop":
            self.estop()
        elif action == "clear":
            reply = self.link.request("clear")
            self.notify("no answer from the robot: press c again" if reply is None
                        else "e-stop cleared" if reply.ok else reply.reason)
        elif action.startswith("step:"):
            self.speeds.set(int(action.split(":", 1)[1]))
        elif action in ("faster", "slower"):
            self.speeds.set(self.speeds.step + (1 if action == "faster" else -1))
        return True

    def estop(self) -> None:
        """Stop sending motion at once, then latch the robot's e-stop (asked up to three times)."""
        self.keys.stop()
        self.streamer.kick()  # zeros go out now, before the query's round trip
        self.estops += 1
        for _ in range(3):
            reply = self.link.request("estop")
            if reply is not None and reply.ok:
                self.notify("EMERGENCY STOP latched on the robot: c clears it")
                return
        self.notify("E-STOP NOT CONFIRMED by the robot: it stops anyway 250 ms after the last command")

    def line(self, width: int) -> str:
        reply = self.link.last_reply
        if self.link.unanswered >= 2 or reply is None:
            lease = "NO ANSWER from the robot"
        elif reply.estop:
            lease = "E-STOP (c clears)"
        elif reply.holder == self.link.session_id:
            lease = "driving" if reply.base == "ok" else f"base: {reply.base}"
        else:
            lease = f"held by {reply.holder}" if reply.holder else "lease lost, claiming"
        linear, angular = self.streamer.last_sent
        parts = [self.config.robot, lease, self.speeds.describe(), f"cmd {linear:+.2f} {angular:+.2f}",
                 self.status.describe()]
        if self.clock() < self._notice_until:
            parts.append(self._notice)
        text = " | ".join(parts)
        return text if len(text) <= width else text[:max(width - 1, 0)] + "~"


def run_teleop(config: TeleopClientConfig, fd_in: Optional[int] = None, out: Optional[TextIO] = None) -> TeleopResult:
    """Drive `config.robot` from the terminal `fd_in` (default stdin), the status line on `out` (default stdout)."""
    fd_in = sys.stdin.fileno() if fd_in is None else fd_in
    out = sys.stdout if out is None else out
    if not os.isatty(fd_in):
        raise UserError("rag3dsg teleop reads keys from a terminal, and standard input is not one "
                        "(run it in a terminal, not through a pipe)")
    speeds = SpeedSteps(config.max_linear_mps, config.max_angular_rps, config.speed_steps, config.start_step)
    keys = KeyDrive(speeds, config.hold_s, config.first_hold_s)
    pad = reader = None
    if config.input == "gamepad":  # before claiming anything: no evdev or no gamepad is one line
        from backend.teleop.gamepad import GamepadReader

        pad = GamepadDrive(speeds, config.gamepad.deadzone)
        reader = GamepadReader.open(config.gamepad, pad)
    session_id = new_session_id(config.operator)
    try:
        session = open_session(config.zenoh)
    except BaseException:
        if reader is not None:
            reader.close()
        raise
    link = status = streamer = None
    try:
        status = RobotStatus()
        chassis = session.declare_subscriber(chassis_key_expr(config.robot), status.on_sample)  # noqa: F841 (held while driving)
        link = OperatorLink(session, config.robot, session_id, config.query_timeout_s)
        reply = link.claim(config.connect_timeout_s)
        if reply is None:
            raise UserError(f"no command gate answers on {teleop_key(config.robot)} after {config.connect_timeout_s:g} s: "
                            f"is `edge-agent run --robot {config.robot} --teleop.enabled` running, and reachable with "
                            "these --zenoh.* settings (mode, connect, listen)?")
        if not reply.ok:
            raise UserError(f"robot {config.robot} refused the claim: {reply.reason}")
        link.start_lease_keeper(config.renew_s)

        def wanted(now: float) -> Optional[Velocity]:
            if link.estopped:
                return None
            from_pad = pad.velocity(now) if pad is not None else None
            return from_pad if from_pad is not None else keys.velocity(now)

        streamer = TwistStreamer(link, wanted, config.rate_hz).start()
        operator = Operator(config, link, status, speeds, keys, streamer)
        if reader is not None:
            reader.start(operator.handle)
        out.write(f"driving {config.robot} as {session_id} (Twists on {cmd_vel_key(config.robot)})\n")
        run_keyboard(operator, fd_in, out)
        return TeleopResult(session_id, streamer.sent, operator.estops)
    finally:
        if reader is not None:
            reader.close()
        if streamer is not None:
            streamer.close()
        if link is not None:
            link.close()
        session.close()
