"""ROBOTIS Dynamixel X-series servos as a palro robot (`palro sim --backend dynamixel`).

control_table (registers and units as data), joint_map (the TOML map and the
one tick <-> radian conversion), servo_bus (the serial port through
dynamixel-sdk), faults (which servo, why), backend (the RobotBackend),
tools (scan, calibrate). docs/hardware.md is the user's side.
"""
