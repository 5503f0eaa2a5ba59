"""The listener: the instructor's voice as rewards and instructions (issue 12)."""
