"""The trainer service (`palro trainer`): RNNPB training jobs on takes fetched from the recorder, and
the versioned model store. Beside it: the client that starts jobs and the client that fetches models."""
