"""The robot: its model (joints, limits, URDF), the backend contract an emulator or a hardware
adapter implements, the safety filter, motion profiles, the node that serves any backend on the bus
(`palro sim`), and the client every other process uses to talk to a robot."""
