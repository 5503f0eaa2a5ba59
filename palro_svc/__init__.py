"""palro services and their shared core."""
