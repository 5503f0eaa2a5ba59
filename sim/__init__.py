"""The PyBullet emulator of a PALRO-class humanoid.

`sim.humanoid` holds the robot as a table and writes `sim/palro.urdf`;
`sim.pybullet_backend` is the only module that imports PyBullet.
"""
