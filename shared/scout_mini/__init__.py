"""The Agilex SCOUT MINI's CAN protocol (AgileX protocol V2) and its skid-steer kinematics:
shared by the robot's driver (edge_agent/sensors/scout_mini.py) and the simulated base
(shared/sim/scout_base.py), so both speak exactly the same frames."""
