"""End-to-end jobs over the running services: the main job (`palro demo`), the local stack it and
`palro up` start, evaluation, figures and recognition."""
