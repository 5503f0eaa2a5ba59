"""The robot: its model (joints, limits, URDF; the PALRO-class humanoid in `palro`), the backend
contract an emulator or a hardware adapter implements and the registry that finds backends by entry
point, the camera, the safety filter, motion profiles, the node that serves any backend on the bus
(`palro sim`), and the client every other process uses to talk to a robot."""
