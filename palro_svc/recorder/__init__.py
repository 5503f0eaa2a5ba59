"""The recorder service (`palro recorder`): records joint states into takes and serves the take
store. Beside it: its client, the crash-safe store, the MCAP take file, CSV import/export, keyframe
choreographies and the player that records them, and the logic of a take taught by hand."""
