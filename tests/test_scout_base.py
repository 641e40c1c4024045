"""The SCOUT MINI driver (edge_agent/sensors/scout_mini.py) against the simulated base
(shared/sim/scout_base.py) on python-can's virtual bus, with real threads; the simulated base's
model on its own clock; and `edge-agent run` recording the chassis."""

from __future__ import annotations

import math
import os
import signal
import threading
import time
import uuid
from pathlib import Path

import can
import pytest
from rosbags.highlevel import AnyReader

from edge_agent.cli import main as edge_agent
from edge_agent.config import AgentConfig
from edge_agent.pipeline import EdgePipeline
from edge_agent.sensors.base import TopicMessage
from edge_agent.sensors.scout_mini import BaseLinkDown, ScoutBaseConfig, ScoutMini
from shared import messages, topics
from shared.messages import DiagnosticLevel
from shared.scout_mini import protocol as p
from shared.sim.scout_base import ScoutBaseModel, SimBaseConfig, SimulatedScoutBase
from tests.doubles.flaky_can import FlakyCanLink


def new_channel() -> str:
    return f"scout-{uuid.uuid4().hex[:10]}"


def driver_config(channel: str, **overrides) -> ScoutBaseConfig:
    values = dict(enabled=True, interface="virtual", channel=channel, reconnect_initial_s=0.05, reconnect_max_s=0.2,
                  link_timeout_s=0.3, status_period_s=0.2, enable_retry_s=0.3)
    values.update(overrides)
    return ScoutBaseConfig(**values)


def wait_until(predicate, timeout_s: float = 3.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not reached within {timeout_s} s")
        time.sleep(0.01)


def drive(driver: ScoutMini, linear: float, angular: float, seconds: float) -> None:
    """What the teleop gate does: one command every 20 ms for `seconds`."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        driver.send_motion(linear, angular)
        time.sleep(0.02)


class Listener:
    """Another node on the channel: every frame the driver and the base send, in order."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[can.Message] = []

    def drain(self) -> list[can.Message]:
        while (msg := self.bus.recv(timeout=0)) is not None:
            self.frames.append(msg)
        return self.frames

    def sent_by_driver(self) -> list[tuple[int, bytes]]:
        return [(m.arbitration_id, bytes(m.data)) for m in self.drain() if m.arbitration_id in (0x111, 0x421)]

    def close(self) -> None:
        self.bus.shutdown()


def of_topic(samples: list, topic: topics.Topic) -> list:
    """The messages of `topic` a driver handed over, through CDR and back (as the recorder stores them)."""
    return [messages.decode(messages.encode(s.message), topic.msgtype) for s in list(samples)
            if isinstance(s, TopicMessage) and s.topic is topic]


ZERO = p.encode_motion(0.0, 0.0)
ENABLE = p.enable_can_control()


# the model on its own clock -------------------------------------------------------------------
def scripted_drive(model: ScoutBaseModel) -> list[p.CanFrame]:
    """2 s at 0.5 m/s, then a 90 degree turn at 1 rad/s, then zero; a command every 20 ms (2 ticks)."""
    sent = []
    model.receive(*ENABLE)
    for phase, (linear, angular, seconds) in enumerate([(0.5, 0.0, 2.0), (0.0, 1.0, math.pi / 2), (0.0, 0.0, 1.0)]):
        for tick in range(round(seconds / model.config.tick_s)):
            if tick % 2 == 0:
                model.receive(*p.encode_motion(linear, angular))
            sent += model.step()
    return sent


def test_the_model_drives_the_scripted_sequence_and_is_deterministic_given_its_seed():
    first, again, other = ScoutBaseModel(SimBaseConfig(seed=5)), ScoutBaseModel(SimBaseConfig(seed=5)), \
        ScoutBaseModel(SimBaseConfig(seed=6))
    frames = scripted_drive(first)
    assert frames == scripted_drive(again) and (first.pose.x, first.pose.yaw) == (again.pose.x, again.pose.yaw)
    scripted_drive(other)
    assert other.pose.x != first.pose.x  # the slip noise follows the seed
    assert math.hypot(first.pose.x, first.pose.y) == pytest.approx(1.0, rel=0.05)
    assert math.degrees(first.pose.yaw) == pytest.approx(90.0, abs=5.0)
    # 0x211, 0x221 and 0x311 every 20 ms, the BMS once a second
    ids = [f.arbitration_id for f in frames]
    seconds = first.time_s
    assert ids.count(0x211) == ids.count(0x221) == ids.count(0x311) == round(seconds / 0.02)
    assert ids.count(0x361) == int(seconds)


def test_the_model_stops_500_ms_after_the_last_command_and_ignores_commands_before_the_enable():
    model = ScoutBaseModel(SimBaseConfig(slip_std=0.0))
    model.receive(*p.encode_motion(0.4, 0.0))
    model.step()
    assert (model.commands_ignored, model.commands_obeyed, model.linear_mps) == (1, 0, 0.0)
    model.receive(*ENABLE)
    model.receive(*p.encode_motion(0.4, 0.0))  # at t = 0.01 s
    for _ in range(50):  # to t = 0.51 s: 0.5 s after the command, not more
        model.step()
    assert model.linear_mps == pytest.approx(0.4) and model.timeouts == 0
    model.step()
    assert model.timeouts == 1 and model.linear_mps == pytest.approx(0.39)  # braking at 1 m/s^2
    for _ in range(39):
        model.step()
    assert model.linear_mps == pytest.approx(0.0, abs=1e-12)


def test_a_faulted_base_stops_and_ignores_commands_until_the_fault_clears():
    model = ScoutBaseModel(SimBaseConfig(slip_std=0.0))
    model.receive(*ENABLE)
    model.set_fault(error_code=0x0001)
    model.receive(*p.encode_motion(0.4, 0.0))
    model.step()
    assert model.commands_ignored == 1 and model.linear_mps == 0.0
    model.set_fault(error_code=p.WARNING_MASK)  # a warning only: the base drives
    model.receive(*p.encode_motion(0.4, 0.0))
    model.step()
    assert model.commands_obeyed == 1 and model.linear_mps > 0


# the driver and the simulated base, real threads -------------------------------------------------
@pytest.fixture
def channel() -> str:
    return new_channel()


@pytest.fixture
def listener(channel):
    node = Listener(channel)
    yield node
    node.close()


def test_no_motion_before_the_control_mode_enable(channel):
    raw = can.Bus(interface="virtual", channel=channel)
    try:
        with SimulatedScoutBase(channel) as sim:
            for _ in range(15):
                raw.send(can.Message(arbitration_id=0x111, data=p.encode_motion(0.5, 0.0).data, is_extended_id=False))
                time.sleep(0.02)
            time.sleep(0.05)
            with sim.lock:
                assert (sim.model.pose.x, sim.model.commands_obeyed) == (0.0, 0)
                assert sim.model.commands_ignored >= 10 and sim.model.control_mode == p.ControlMode.RC
            raw.send(can.Message(arbitration_id=0x421, data=ENABLE.data, is_extended_id=False))
            for _ in range(15):
                raw.send(can.Message(arbitration_id=0x111, data=p.encode_motion(0.5, 0.0).data, is_extended_id=False))
                time.sleep(0.02)
            with sim.lock:
                assert sim.model.control_mode == p.ControlMode.CAN and sim.model.pose.x > 0.01
    finally:
        raw.shutdown()


def test_the_driver_asks_for_can_mode_and_zero_before_anything_else(channel, listener):
    samples: list = []
    with SimulatedScoutBase(channel):
        driver = ScoutMini(driver_config(channel))
        driver.start(samples.append)
        try:
            wait_until(lambda: driver.status().control_mode == p.ControlMode.CAN, what="CAN mode")
            driver.send_motion(0.2, 0.1)
        finally:
            driver.stop()
    sent = listener.sent_by_driver()
    assert sent[:2] == [ENABLE, ZERO]  # on opening the bus
    assert p.encode_motion(0.2, 0.1) in sent and sent[-1] == ZERO  # stop() ends with a zero
    applied = of_topic(samples, topics.CMD_VEL)
    assert [(m.twist.linear.x, m.twist.angular.z) for m in applied].count((0.2, 0.1)) == 1
    assert all(m.header.frame_id == "base_link" for m in applied)


def test_a_base_held_by_the_remote_controller_is_reported_and_asked_again(channel, listener):
    samples: list = []
    with SimulatedScoutBase(channel, config=SimBaseConfig(rc_holds_control=True)) as sim:
        driver = ScoutMini(driver_config(channel))
        driver.start(samples.append)
        try:
            wait_until(lambda: driver.status().link_up, what="link up")
            time.sleep(1.0)
            driver.send_motion(0.5, 0.0)  # the link is up: sent, and the base ignores it
            status = driver.status()
            with sim.lock:
                assert sim.model.pose.x == 0.0
        finally:
            driver.stop()
    assert status.control_mode == p.ControlMode.RC and not status.can_drive
    enables = [f for f in listener.sent_by_driver() if f == ENABLE]
    assert len(enables) >= 3  # once on opening, then every enable_retry_s (0.3 s) while it says RC
    last = of_topic(samples, topics.CHASSIS_DIAGNOSTICS)[-1].status[0]
    assert last.level == DiagnosticLevel.WARN and "not CAN" in last.message


def test_the_base_stops_by_itself_when_commands_stop(channel):
    with SimulatedScoutBase(channel, config=SimBaseConfig(slip_std=0.0)) as sim:
        driver = ScoutMini(driver_config(channel))
        driver.start(lambda sample: None)
        try:
            wait_until(lambda: driver.status().control_mode == p.ControlMode.CAN, what="CAN mode")
            drive(driver, 0.5, 0.0, 0.6)
            last_command = time.monotonic()
            with sim.lock:
                assert sim.model.linear_mps > 0.4

            def stopped() -> bool:
                with sim.lock:
                    return sim.model.linear_mps == 0.0
            wait_until(stopped, timeout_s=3.0, what="the base at rest")
            took = time.monotonic() - last_command
            with sim.lock:
                assert sim.model.timeouts == 1
            # 500 ms of the command timeout, then braking from 0.5 m/s at 1 m/s^2
            assert 0.5 + 0.4 < took < 2.0  # a loaded machine may step the base late, never early
            wait_until(lambda: driver.status().linear_mps == 0.0, what="the driver's measured speed at zero")
        finally:
            driver.stop()


def test_a_link_that_goes_down_is_reported_and_zero_is_commanded_when_it_is_back(channel, listener, caplog):
    link = FlakyCanLink(channel)
    samples: list = []
    with SimulatedScoutBase(channel):
        driver = ScoutMini(driver_config(channel), bus_factory=link.open)
        driver.start(samples.append)
        try:
            wait_until(lambda: driver.status().control_mode == p.ControlMode.CAN, what="CAN mode")
            drive(driver, 0.3, 0.0, 0.2)
            link.cut()  # bus-off, then the adapter is gone
            wait_until(lambda: not driver.status().link_up, what="link down")
            status = driver.status()
            assert "cut" in status.link_problem and not status.can_drive
            with pytest.raises(BaseLinkDown, match="CAN link down"):
                driver.send_motion(0.3, 0.0)
            wait_until(lambda: link.refused >= 2, what="reopen attempts")
            down = of_topic(samples, topics.CHASSIS_DIAGNOSTICS)[-1].status[0]
            assert down.level == DiagnosticLevel.ERROR and "CAN link down" in down.message
            assert driver.health_report()[1] == DiagnosticLevel.ERROR
            listener.drain()
            before = len(listener.frames)
            odometry_before = len(of_topic(samples, topics.CHASSIS_ODOMETRY))
            link.restore()
            wait_until(lambda: driver.status().link_up, what="link back")
            time.sleep(0.2)
            # before stop(), which sends a zero of its own
            after = [(m.arbitration_id, bytes(m.data)) for m in listener.drain()[before:] if m.arbitration_id in (0x111, 0x421)]
        finally:
            driver.stop()
    assert any("CAN link down" in r.getMessage() for r in caplog.records if r.levelname == "WARNING")
    assert driver.stats.reconnects == 1 and link.opened == 2
    assert after[:2] == [ENABLE, ZERO]  # the first thing the base hears again is CAN mode and zero
    assert len(of_topic(samples, topics.CHASSIS_ODOMETRY)) > odometry_before  # and recording went on


def test_a_silent_base_is_reported_and_gets_zero_when_it_speaks_again(channel, listener):
    samples: list = []
    driver = ScoutMini(driver_config(channel))
    sim = SimulatedScoutBase(channel).start()
    driver.start(samples.append)
    try:
        wait_until(lambda: driver.status().link_up, what="link up")
        sim.stop()  # powered off: the bus stays, the frames stop
        wait_until(lambda: not driver.status().link_up, what="link down")
        assert "no frame from the base" in driver.status().link_problem
        with pytest.raises(BaseLinkDown):
            driver.send_motion(0.2, 0.0)
        listener.drain()
        before = len(listener.frames)
        sim = SimulatedScoutBase(channel).start()
        wait_until(lambda: driver.status().link_up, what="link back")
        time.sleep(0.1)
        # before stop(), which sends a zero of its own
        after = [(m.arbitration_id, bytes(m.data)) for m in listener.drain()[before:] if m.arbitration_id in (0x111, 0x421)]
    finally:
        driver.stop()
        sim.stop()
    assert after[:2] == [ENABLE, ZERO]
    assert driver.link_losses == 1


def test_battery_and_diagnostics_decode(channel):
    samples: list = []
    config = SimBaseConfig(bms_period_s=0.2, battery_voltage=25.6, battery_soc_pct=90)
    with SimulatedScoutBase(channel, config=config) as sim:
        driver = ScoutMini(driver_config(channel))
        driver.start(samples.append)
        try:
            wait_until(lambda: driver.status().battery_soc_pct == 90, what="the BMS")
            time.sleep(0.3)
            battery = of_topic(samples, topics.CHASSIS_BATTERY)[-1]
            assert battery.voltage == pytest.approx(25.6, abs=1e-5) and battery.percentage == pytest.approx(0.9)
            assert battery.present and battery.temperature == pytest.approx(28.0)
            healthy = of_topic(samples, topics.CHASSIS_DIAGNOSTICS)[-1].status[0]
            values = {kv.key: kv.value for kv in healthy.values}
            assert healthy.level == DiagnosticLevel.OK and values["control_mode"] == "can"
            assert values["vehicle_state"] == "normal" and values["battery_voltage"] == "25.6"
            with sim.lock:
                sim.model.set_fault(error_code=0x0001)
            wait_until(lambda: driver.status().fault, what="the fault")
            time.sleep(0.05)
            fault = of_topic(samples, topics.CHASSIS_DIAGNOSTICS)[-1].status[0]
            assert fault.level == DiagnosticLevel.ERROR and fault.message == "battery under-voltage failure"
            assert {kv.key: kv.value for kv in fault.values}["error_code"] == "0x0001"
            status = driver.status()
            assert (status.error_code, status.errors, status.can_drive) == (1, ("battery under-voltage failure",), False)
            values, level = driver.health_report()
            assert level == DiagnosticLevel.ERROR and "battery 25.6 V" in values["message"]
            with sim.lock:
                sim.model.set_fault(error_code=p.WARNING_MASK)
            wait_until(lambda: driver.status().error_code == p.WARNING_MASK, what="the warning")
            time.sleep(0.05)
            warning = of_topic(samples, topics.CHASSIS_DIAGNOSTICS)[-1].status[0]
            assert warning.level == DiagnosticLevel.WARN and driver.status().can_drive
        finally:
            driver.stop()


def test_run_with_the_base_but_no_can_interface_is_one_line_and_no_capture(tmp_path, capsys):
    missing = f"nocan{uuid.uuid4().hex[:6]}"
    assert edge_agent(["run", "--camera", "none", "--imu", "none", "--odometry", "none", "--base.enabled",
                       "--base.channel", missing, "--out", str(tmp_path), "--recorder.capture-name", "cap"]) == 2
    err = capsys.readouterr().err
    assert f"CAN interface {missing} does not exist" in err and "scout_mini.md" in err
    assert not (tmp_path / "cap").exists()


def test_without_the_interface_at_start_the_driver_keeps_trying(caplog):
    driver = ScoutMini(ScoutBaseConfig(enabled=True, channel=f"nocan{uuid.uuid4().hex[:6]}", require_device_at_start=False,
                                       reconnect_initial_s=0.05, reconnect_max_s=0.1))
    driver.require_present()  # no error: it waits for the interface
    driver.start(lambda sample: None)
    try:
        wait_until(lambda: driver.open_failures >= 3, what="reopen attempts")
        assert not driver.status().link_up
        with pytest.raises(BaseLinkDown):
            driver.send_motion(0.1, 0.0)
    finally:
        driver.stop()


# the recording ------------------------------------------------------------------------------------
def read_capture(capture_dir: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([capture_dir]) as reader:
        for connection, _, raw in reader.messages():
            out.setdefault(connection.topic, []).append(messages.decode(raw, connection.msgtype))
    return out


def test_edge_agent_run_with_the_base_records_the_chassis(channel, tmp_path):
    capture = tmp_path / "cap"

    def interrupt_once_recording() -> None:
        deadline = time.monotonic() + 20
        while not list(capture.glob("*.mcap")) and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(1.5)
        os.kill(os.getpid(), signal.SIGINT)

    with SimulatedScoutBase(channel):
        timer = threading.Thread(target=interrupt_once_recording, daemon=True)
        timer.start()
        code = edge_agent(["run", "--camera", "none", "--imu", "none", "--odometry", "none", "--base.enabled",
                           "--base.interface", "virtual", "--base.channel", channel, "--out", str(tmp_path),
                           "--recorder.capture-name", "cap", "--health.interval-s", "0.5", "--health.no-console"])
        timer.join()
    assert code == 0
    recorded = read_capture(capture)
    odometry = recorded[topics.CHASSIS_ODOMETRY.name]
    assert len(odometry) > 30 and {(o.header.frame_id, o.child_frame_id) for o in odometry} == {("odom", "base_link")}
    assert recorded[topics.CHASSIS_BATTERY.name] and recorded[topics.CHASSIS_DIAGNOSTICS.name]
    assert [(c.twist.linear.x, c.twist.angular.z) for c in recorded[topics.CMD_VEL.name]][0] == (0.0, 0.0)
    health = [s for h in recorded[topics.AGENT_HEALTH.name] for s in h.status if s.name == "edge_agent: scout_mini"]
    assert health and "battery 25.6 V" in health[-1].message


@pytest.mark.slow
def test_closed_loop_2_s_at_half_a_metre_per_second_then_a_quarter_turn(channel, tmp_path):
    """The scripted teleop sequence through the driver to the simulated base: it moves 1.0 m and
    turns 90 degrees, and /chassis/odom in the capture says so."""
    config = AgentConfig(camera="none", imu="none", odometry="none", base=driver_config(channel))
    config.recorder.output_dir = str(tmp_path)
    config.recorder.capture_name = "cap"
    config.health.console = False
    with SimulatedScoutBase(channel, config=SimBaseConfig(seed=3)) as sim:
        driver = ScoutMini(config.base)
        pipeline = EdgePipeline(config, [driver])
        stop = threading.Event()
        worker = threading.Thread(target=pipeline.run, args=(stop,))
        worker.start()
        try:
            wait_until(lambda: driver.status().control_mode == p.ControlMode.CAN, what="CAN mode")
            drive(driver, 0.5, 0.0, 2.0)
            drive(driver, 0.0, 1.0, math.pi / 2)
            driver.send_motion(0.0, 0.0)

            def at_rest() -> bool:
                with sim.lock:
                    return sim.model.linear_mps == 0.0 and sim.model.angular_rps == 0.0
            wait_until(at_rest, what="the base at rest")
            time.sleep(0.1)  # the last wheel odometry frames
            truth = sim.pose()
        finally:
            stop.set()
            worker.join()
    assert math.hypot(truth.x, truth.y) == pytest.approx(1.0, rel=0.05)
    assert math.degrees(truth.yaw) == pytest.approx(90.0, abs=5.0)
    last = read_capture(tmp_path / "cap")[topics.CHASSIS_ODOMETRY.name][-1]
    position, yaw = messages.pose_from_msg(last).translation, messages.pose_from_msg(last).yaw()
    assert math.hypot(position[0], position[1]) == pytest.approx(1.0, rel=0.05)
    assert math.degrees(yaw) == pytest.approx(90.0, abs=5.0)
