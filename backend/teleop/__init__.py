"""`rag3dsg teleop`: drive a robot from the operator's machine, through the robot's command gate.

In data-flow order: `keyboard.py` (keys from the terminal) and `gamepad.py` (evdev, deadman)
set `intent.py` (what velocity the operator asks for, and for how long), `link.py` puts it on
Zenoh as Twists and keeps the lease (the contract is shared/teleop.py), `status.py` shows the
robot's chassis stream, `client.py` runs them together. It never imports edge_agent.
"""
