"""The teleop command gate's safety rules (edge_agent/teleop/gate.py), each on a fake clock, and
its runner in real time."""

from __future__ import annotations

import time

import pytest

from edge_agent.teleop.gate import CommandGate, GateConfig, GateRunner
from edge_agent.sensors.scout_mini_messages import BaseStatus
from shared.errors import ConfigError
from shared.scout_mini import protocol as p
from tests.doubles.recording_base import RecordingBase

A, B = "alice@laptop/1", "bob@server/2"


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def make_gate(**limits):
    clock, base = FakeClock(), RecordingBase()
    gate = CommandGate(base, GateConfig(**limits), clock=clock)
    return gate, base, clock


def run_ticks(gate: CommandGate, clock: FakeClock, n: int, dt: float = 0.02) -> list[tuple[float, float]]:
    out = []
    for _ in range(n):
        clock.advance(dt)
        out.append(gate.tick())
    return out


def claimed_gate(**limits):
    gate, base, clock = make_gate(**limits)
    gate.tick()  # the first tick reads the base: until then its state is unknown and commands are refused
    assert gate.request("claim", A).ok
    return gate, base, clock


def test_speeding_up_is_limited_by_the_acceleration_and_the_speed_by_the_maximum():
    gate, base, clock = claimed_gate(max_linear_accel_mps2=1.0, max_angular_accel_rps2=2.0)
    sent = []
    for _ in range(60):  # keep commanding, as an operator does at 20 Hz (every other tick here)
        assert gate.command(A, 5.0, -3.0) is None
        sent += run_ticks(gate, clock, 1)
    assert sent[0] == pytest.approx((0.02, -0.04))
    assert sent[24] == pytest.approx((0.5, -1.0))  # angular reaches its 1 rad/s limit after 0.5 s
    assert sent[49] == pytest.approx((1.0, -1.0))
    assert max(abs(linear) for linear, _ in base.commands()) == pytest.approx(1.0)
    steps = [b[0] - a[0] for a, b in zip(sent, sent[1:])]
    assert max(steps) <= 0.02 + 1e-9


def test_slowing_down_is_at_once_and_a_reversal_passes_through_zero():
    gate, base, clock = claimed_gate()
    for _ in range(30):
        gate.command(A, 0.5, 0.0)
        run_ticks(gate, clock, 1)
    assert gate.state().linear_mps == pytest.approx(0.5)
    gate.command(A, 0.1, 0.0)
    assert run_ticks(gate, clock, 1) == [pytest.approx((0.1, 0.0))]
    gate.command(A, -0.5, 0.0)
    assert run_ticks(gate, clock, 1) == [pytest.approx((-0.02, 0.0))]


def test_no_command_for_250_ms_gives_zero():
    gate, base, clock = claimed_gate()
    gate.command(A, 0.3, 0.2)
    last_command = clock.now
    assert gate.next_deadline() == pytest.approx(last_command + 0.25)
    sent = run_ticks(gate, clock, 12)  # 0.24 s
    assert all(linear > 0 and angular > 0 for linear, angular in sent)
    clock.now = last_command + 0.25
    assert gate.tick() == (0.0, 0.0)
    assert gate.next_deadline() is None
    assert all(s == (0.0, 0.0) for s in run_ticks(gate, clock, 5))


def test_an_emergency_stop_latches_until_the_holder_clears_it_and_then_needs_a_fresh_command():
    gate, base, clock = claimed_gate()
    for _ in range(10):
        gate.command(A, 0.5, 0.0)
        run_ticks(gate, clock, 1)
    reply = gate.request("estop", B)  # anyone may stop the robot, holder or not
    assert reply.ok and reply.estop and gate.state().estop_by == B
    assert gate.tick() == (0.0, 0.0)
    assert gate.command(A, 0.5, 0.0) == "emergency stop latched: clear it first"
    for _ in range(10):  # it stays latched however long the operator waits
        clock.advance(1.0)
        assert gate.request("renew", A).estop
        assert gate.tick() == (0.0, 0.0)
    refused = gate.request("clear", B)  # not the holder
    assert not refused.ok and "only the operator holding the robot" in refused.reason and f"held by {A}" in refused.reason
    assert gate.state().estop
    assert gate.request("clear", A).ok and not gate.state().estop
    assert run_ticks(gate, clock, 3) == [(0.0, 0.0)] * 3  # nothing moves until the operator commands again
    assert gate.command(A, 0.5, 0.0) is None
    assert run_ticks(gate, clock, 1)[0][0] > 0


def test_a_second_operator_is_refused_while_the_first_holds_the_lease():
    gate, base, clock = claimed_gate()
    refused = gate.request("claim", B)
    assert not refused.ok and refused.holder == A and f"held by {A}" in refused.reason
    assert gate.command(B, 0.5, 0.0) == f"the robot is held by {A}"
    assert run_ticks(gate, clock, 3) == [(0.0, 0.0)] * 3
    assert gate.state().refused == 1
    # the holder's commands keep its lease alive well past lease_timeout_s
    for _ in range(30):
        gate.command(A, 0.2, 0.0)
        clock.advance(0.1)
    assert not gate.request("claim", B).ok
    assert not gate.request("release", B).ok  # only the holder releases
    assert gate.request("release", A).ok and gate.state().holder is None
    assert gate.tick() == (0.0, 0.0)  # a released robot stops at once
    assert gate.request("claim", B).ok and gate.state().holder == B


def test_a_silent_holders_lease_lapses_and_a_lapsed_holder_is_told_to_claim_again():
    gate, base, clock = claimed_gate(lease_timeout_s=2.0)
    clock.advance(1.5)
    assert gate.request("renew", A).ok
    clock.advance(1.9)
    assert not gate.request("claim", B).ok
    clock.advance(0.2)
    assert gate.request("claim", B).ok
    renew = gate.request("renew", A)
    assert not renew.ok and "claim it" in renew.reason
    assert gate.command(A, 0.3, 0.0) == f"the robot is held by {B}"


def test_commands_are_refused_and_zero_sent_while_the_base_reports_an_error():
    gate, base, clock = claimed_gate()
    for _ in range(10):
        gate.command(A, 0.5, 0.0)
        run_ticks(gate, clock, 1)
    base.state.error_code = 0x0004
    assert gate.tick() == (0.0, 0.0)  # the first tick that sees the error stops the robot
    assert gate.command(A, 0.5, 0.0) == "the base refuses commands: base error 0x0004"
    assert gate.request("state", A).base == "base error 0x0004"
    assert run_ticks(gate, clock, 2) == [(0.0, 0.0)] * 2
    base.state.error_code = 0
    assert run_ticks(gate, clock, 3) == [(0.0, 0.0)] * 3  # the stale command is not resumed
    assert gate.command(A, 0.5, 0.0) is None and run_ticks(gate, clock, 1)[0][0] > 0


def test_commands_are_refused_while_the_can_link_is_down_and_zero_goes_out_when_it_is_back():
    gate, base, clock = claimed_gate()
    gate.command(A, 0.5, 0.0)
    run_ticks(gate, clock, 1)
    base.state.link_up = False
    base.fail_sends = True
    assert gate.tick() == (0.0, 0.0)
    assert gate.command(A, 0.5, 0.0) == "the base refuses commands: CAN link down"
    assert gate.state().send_errors == 1
    base.state.link_up, base.fail_sends = True, False
    n = base.count()
    run_ticks(gate, clock, 1)
    assert base.commands()[n:] == [(0.0, 0.0)]


def test_a_base_whose_status_raises_is_not_trusted():
    gate, base, clock = claimed_gate()

    def broken():
        raise RuntimeError("driver not started")

    base.status = broken
    assert gate.tick() == (0.0, 0.0)
    assert "base status unavailable (driver not started)" in gate.command(A, 0.1, 0.0)


def test_nothing_moves_before_the_base_reported_nor_without_a_claim():
    gate, base, clock = make_gate()
    gate.request("claim", A)
    assert gate.command(A, 0.1, 0.0) == "the base refuses commands: no base status yet"
    gate.tick()
    gate.request("release", A)
    assert gate.command(A, 0.1, 0.0) == "no operator holds the robot: claim it first"
    assert gate.command(A, float("nan"), 0.0).startswith("non-finite velocity")


def test_bad_requests_are_answered_with_the_problem():
    gate, _, _ = make_gate()
    assert "unknown op 'drive'" in gate.request("drive", A).reason
    assert "session id" in gate.request("claim", "").reason
    assert not gate.request("claim", "x" * 200).ok


@pytest.mark.parametrize("field, value", [("max_linear_mps", 0.0), ("rate_hz", -1.0), ("command_timeout_s", float("nan")),
                                          ("lease_timeout_s", 0.1)])
def test_a_bad_limit_is_a_config_error(field, value):
    with pytest.raises(ConfigError, match=field):
        GateConfig(**{field: value})


def test_the_runner_sends_at_its_rate_with_no_operator_and_zero_right_after_the_timeout():
    base = RecordingBase()
    gate = CommandGate(base, GateConfig(rate_hz=50.0))
    runner = GateRunner(gate).start()
    try:
        time.sleep(0.5)
        idle = base.commands()
        assert 15 <= len(idle) <= 30 and set(idle) == {(0.0, 0.0)}
        assert gate.request("claim", A).ok
        start = base.count()
        assert gate.command(A, 0.5, 0.0) is None
        commanded = time.monotonic()
        moving = base.wait_for(lambda linear, _: linear > 0, 1.0, since=start)
        assert moving is not None and moving[0] - commanded < 0.05  # ticks at once on a command
        stopped = base.wait_for(lambda linear, _: linear == 0.0, 1.0, since=start)
        assert stopped is not None and 0.24 <= stopped[0] - commanded < 0.30
    finally:
        runner.close()
    assert base.commands()[-1] == (0.0, 0.0)


class DriverStatusBase(RecordingBase):
    """Test double: the recording base, reporting the SCOUT MINI driver's own status dataclass."""

    def __init__(self, **status) -> None:
        super().__init__()
        self.driver_status = BaseStatus(**status)

    def status(self) -> BaseStatus:
        return self.driver_status


def test_the_under_voltage_warning_still_drives_and_a_fault_or_another_control_mode_does_not():
    clock = FakeClock()
    drivable = dict(link_up=True, control_mode=int(p.ControlMode.CAN), vehicle_state=int(p.VehicleState.NORMAL))
    base = DriverStatusBase(error_code=p.WARNING_MASK, **drivable)  # the buzzer sounds, the base still drives
    gate = CommandGate(base, GateConfig(), clock=clock)
    gate.tick()
    assert gate.request("claim", A).ok
    assert gate.command(A, 0.5, 0.0) is None and run_ticks(gate, clock, 1)[0][0] > 0
    base.driver_status = BaseStatus(error_code=p.WARNING_MASK | 0x0004, **drivable)  # remote control link lost
    assert gate.tick() == (0.0, 0.0)
    assert gate.command(A, 0.5, 0.0) == "the base refuses commands: base error 0x0006"
    base.driver_status = BaseStatus(link_up=True, control_mode=int(p.ControlMode.RC),
                                    vehicle_state=int(p.VehicleState.NORMAL))
    assert gate.tick() == (0.0, 0.0)
    assert gate.command(A, 0.5, 0.0) == "the base refuses commands: base not in CAN command mode"
