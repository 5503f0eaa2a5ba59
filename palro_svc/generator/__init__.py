"""The generator service (`palro generator`): streams the joint targets of learned primitives
(eq. (7) rollouts) to a robot. Beside it: the client that plays and compares (`palro act`)."""
