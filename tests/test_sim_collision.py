"""The synthetic robot's footprint against the world (shared/sim/collision.py), and the simulated
base refusing a step into an obstacle (shared/sim/scout_base.py's `blocked` check)."""

from __future__ import annotations

import math

from shared.scout_mini import protocol as p
from shared.scout_mini.kinematics import PlanarPose
from shared.sim.collision import FootprintChecker
from shared.sim.scout_base import ScoutBaseModel, SimBaseConfig
from shared.sim.world import Box, Room, World, WorldObject


def small_room() -> World:
    """A 4 x 4 m room with one desk (1.2 x 0.6 m, 0.75 m tall) at (1, 0) and a lamp hanging at (-1, 0)."""
    desk = WorldObject(id=1, category="desk", synonyms=[], center=[1.0, 0.0, 0.375], extent=[1.2, 0.6, 0.75], yaw=0.0,
                       parts=[Box([1.0, 0.0, 0.375], [1.2, 0.6, 0.75])])
    lamp = WorldObject(id=2, category="lamp", synonyms=[], center=[-1.0, 0.0, 2.0], extent=[0.4, 0.4, 0.3], yaw=0.0)
    return World(scene="test", seed=0, room=Room(size=[4.0, 4.0, 2.5]), objects=[desk, lamp])


def test_a_free_pose_passes_and_walls_and_furniture_block():
    check = FootprintChecker(small_room())
    assert check.blocked_by(0.0, 0.0, 0.0) is None
    assert check.blocked_by(-1.0, 0.0, 0.0) is None  # under the hanging lamp
    assert check.blocked_by(0.0, 1.75, 0.0) == "the wall"  # 0.29 m half width past 2.0 m
    assert check.blocked_by(0.0, 1.65, 0.0) is None
    assert check.blocked_by(0.0, 1.65, math.pi / 4) == "the wall"  # turned, a corner reaches the wall
    assert check.blocked_by(0.15, 0.0, 0.0) == "desk 1"  # front at 0.456 m, desk from 0.4 m
    assert check.blocked_by(0.05, 0.0, 0.0) is None


def test_the_base_stops_at_the_desk_instead_of_driving_through_it():
    check = FootprintChecker(small_room())
    model = ScoutBaseModel(SimBaseConfig(slip_std=0.0))
    model.blocked = lambda pose: check.blocked_by(pose.x, pose.y, pose.yaw)  # start frame = map frame here
    model.receive(*_frame(p.ControlModeConfig(p.ControlMode.CAN)))
    for _ in range(300):  # 3 s at 0.5 m/s toward the desk, a command every 20 ms
        if model.ticks % 2 == 0:
            model.receive(*_frame(p.MotionCommand(0.5, 0.0)))
        model.step()
    assert model.blocked_by == "desk 1" and model.blocked_steps > 0
    assert 0.05 < model.pose.x < 0.095 and model.linear_mps == 0.0  # stopped just short of it
    for _ in range(100):  # backing away is free
        if model.ticks % 2 == 0:
            model.receive(*_frame(p.MotionCommand(-0.5, 0.0)))
        model.step()
    assert model.pose.x < 0.0 and model.blocked_by is None


def _frame(value) -> tuple[int, bytes]:
    frame = p.encode(value)
    return frame.arbitration_id, bytes(frame.data)
