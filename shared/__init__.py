"""Contracts shared by the edge agent and the backend.

Message types and topic names, SE(3) and time utilities, typed configuration, the capture on
disk (capture/: its layout, metadata, recorder, reader, recovery and listing), and the
synthetic world used by simulations and tests. Nothing in here may import open3d, rerun or
torch at module level: the edge agent imports this package on the robot.
"""

__version__ = "0.1.0"
