"""The shipped keyframe choreographies (*.toml), installed as the data package
`palro_choreo`; palro_svc.recorder.choreo.shipped() finds them, in a source
checkout and in a non-editable install alike."""
