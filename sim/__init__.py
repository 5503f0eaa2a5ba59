"""The PyBullet emulator of a PALRO-class humanoid, a robot backend like any other.

`palro_sim.humanoid` holds the body as a table and writes the URDF that
`palro_svc.robot.palro` ships; `palro_sim.pybullet_backend` (the emulator),
`palro_sim.scene` (ground, URDF loading, camera), the render worker and
`palro_sim.replay` are the only modules that import PyBullet.
"""
