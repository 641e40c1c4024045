"""Teleoperation on the robot: the command safety gate (`gate.py`) and its Zenoh side (`zenoh_commands.py`)."""
