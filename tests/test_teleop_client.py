"""The teleop client's pieces without a network: keys, the hold model, the gamepad's deadman, the
status line from chassis messages, the shared request/reply contract, the config."""

from __future__ import annotations

import sys

import pytest

from backend.cli import main
from backend.teleop.config import GamepadConfig, TeleopClientConfig
from backend.teleop.gamepad import EV_ABS, EV_KEY, GamepadMapping, resolve_codes
from backend.teleop.intent import GamepadDrive, KeyDrive, SpeedSteps
from backend.teleop.keyboard import KeyDecoder
from backend.teleop.status import RobotStatus
from shared import messages
from shared.errors import ConfigError, UserError
from shared.se3 import Pose
from shared.teleop import TeleopReply, TeleopRequest, decode_twist, encode_twist, teleop_key


def test_keys_and_arrow_sequences_decode_even_split_across_reads():
    decoder = KeyDecoder()
    assert decoder.feed(b"wasd \x1b[A\x1bOB") == ["forward", "left", "backward", "right", "stop", "forward", "backward"]
    assert decoder.feed(b"\x1b") == []  # the rest of an arrow key is still on its way
    assert decoder.feed(b"[") == []
    assert decoder.feed(b"Cq") == ["right", "quit"]
    assert decoder.feed(b"\x1bx3+-e c\x03") == ["step:3", "faster", "slower", "estop", "stop", "clear", "quit"]  # lone Esc, unknown x


class Clock:
    def __init__(self) -> None:
        self.now = 10.0


def test_a_held_key_drives_through_the_repeat_delay_and_a_released_one_stops_within_hold_s():
    speeds = SpeedSteps(1.0, 1.0, steps=5, start=2)
    keys = KeyDrive(speeds, hold_s=0.3, first_hold_s=0.6)
    keys.press("forward", 0.0)
    assert keys.velocity(0.59) == pytest.approx((0.4, 0.0))  # no repeat yet (a terminal waits 0.25-0.6 s)
    repeats = [0.5 + 0.033 * i for i in range(21)]  # the first repeat at 0.5 s, then 30 a second
    for t in repeats:
        keys.press("forward", t)
    assert keys.velocity(repeats[-1] + 0.29) == pytest.approx((0.4, 0.0))
    assert keys.velocity(repeats[-1] + 0.31) is None  # released: stops hold_s after the last repeat
    keys.press("left", 2.0)
    keys.press("right", 2.1)  # another key replaces it at once
    assert keys.velocity(2.15) == pytest.approx((0.0, -0.4))
    speeds.set(5)
    assert keys.velocity(2.2) == pytest.approx((0.0, -1.0))
    keys.stop()
    assert keys.velocity(2.2) is None
    speeds.set(99)
    assert speeds.step == 5 and "step 5/5 (1.00 m/s, 1.00 rad/s)" == speeds.describe()


def test_the_gamepad_drives_only_while_the_deadman_is_held():
    codes = {"deadman_button": 310, "linear_axis": 1, "angular_axis": 0, "estop_button": 305, "clear_button": 315}
    drive = GamepadDrive(SpeedSteps(1.0, 1.0, 5, 5), deadzone=0.1)
    pad = GamepadMapping(drive, codes, ranges={0: (-32768, 32767), 1: (-32768, 32767)})
    pad.event(EV_ABS, 1, -32768)  # stick fully up
    assert drive.velocity(0.0) is None  # no deadman: nothing
    pad.event(EV_KEY, 310, 1)
    assert drive.velocity(0.0) == pytest.approx((1.0, 0.0), abs=1e-4)
    pad.event(EV_ABS, 1, 0)
    pad.event(EV_ABS, 0, 2000)  # inside the deadzone
    assert drive.velocity(0.0) == pytest.approx((0.0, 0.0), abs=1e-4)  # held, centred: zero goes out
    pad.event(EV_ABS, 0, -32768)  # full left
    assert drive.velocity(0.0) == pytest.approx((0.0, 1.0), abs=1e-4)
    pad.event(EV_KEY, 310, 0)
    assert drive.velocity(0.0) is None
    assert pad.event(EV_KEY, 305, 1) == "estop" and pad.event(EV_KEY, 305, 0) is None
    assert pad.event(EV_KEY, 315, 1) == "clear"


def test_without_evdev_the_gamepad_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "evdev", None)  # import evdev raises ImportError
    with pytest.raises(UserError, match=r"pip install evdev"):
        resolve_codes(GamepadConfig())


class Sample:
    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr, self._payload = key, payload

    @property
    def payload(self):
        return self

    def to_bytes(self) -> bytes:
        return self._payload


def test_the_status_shows_speed_battery_and_base_state_from_the_chassis_stream():
    clock = Clock()
    status = RobotStatus(clock=lambda: clock.now)
    assert status.describe() == "no base data yet"
    odom = messages.odometry(1, "odom", "base_link", Pose.identity(), linear_velocity=[0.38, 0, 0],
                             angular_velocity=[0, 0, -0.1])
    status.on_sample(Sample("rag3dsg/scout/chassis/odom", messages.encode(odom)))
    status.on_sample(Sample("rag3dsg/scout/chassis/battery", messages.encode(messages.battery_state(1, "", 25.1, 0.87))))
    diagnostics = messages.diagnostic_array(1, [messages.Diagnostic("scout_mini: base", messages.DiagnosticLevel.OK, "CAN mode"),
                                                messages.Diagnostic("scout_mini: faults", messages.DiagnosticLevel.WARN, "low battery")])
    status.on_sample(Sample("rag3dsg/scout/chassis/diagnostics", messages.encode(diagnostics)))
    status.on_sample(Sample("rag3dsg/scout/chassis/odom", b"\x00\x01garbage"))  # counted, not fatal
    assert status.describe() == "robot +0.38 m/s -0.10 rad/s | battery 25.1 V 87% | base WARN: low battery"
    assert status.bad_samples == 1
    clock.now += 5.0
    assert "(5 s old)" in status.describe()


def test_requests_and_replies_round_trip_and_bad_ones_say_why():
    request = TeleopRequest("claim", "alice/1")
    assert TeleopRequest.from_json(request.to_json()) == request
    reply = TeleopReply(ok=False, op="claim", reason="held by bob/2", holder="bob/2", estop=True, base="CAN link down",
                        lease_timeout_s=2.0)
    assert TeleopReply.from_json(reply.to_json()) == reply
    for bad, message in ((None, "needs a JSON payload"), (b"{", "must be JSON"), (b'{"op": "claim"}', "is {"),
                         (b'{"op": "fly", "session": "a"}', "unknown teleop op"),
                         (b'{"op": "claim", "session": ""}', "non-empty")):
        with pytest.raises(ValueError, match=message):
            TeleopRequest.from_json(bad)
    assert decode_twist(encode_twist(0.5, -0.25)) == (0.5, -0.25)
    with pytest.raises(ValueError, match="finite"):
        encode_twist(float("inf"), 0.0)
    assert teleop_key("scout") == "rag3dsg/scout/@teleop"


@pytest.mark.parametrize("options, message", [({"start_step": 6}, "start_step"), ({"rate_hz": 0}, "rate_hz"),
                                              ({"robot": "a/b"}, "robot name"), ({"operator": "x\n"}, "operator")])
def test_a_bad_client_setting_is_a_config_error(options, message):
    with pytest.raises(ConfigError, match=message):
        TeleopClientConfig(**options)


def test_the_command_is_registered_with_its_flags(capsys):
    assert main(["teleop", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--robot" in text and "--input" in text and "--gamepad.deadman-button" in text
    assert main(["teleop", "--start-step", "9"]) == 2
