"""The PyBullet emulator of a PALRO-class humanoid.

`palro_sim.humanoid` holds the robot as a table and writes `sim/palro.urdf`;
`palro_sim.pybullet_backend` is the only module that imports PyBullet.
"""
