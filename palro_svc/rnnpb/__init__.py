"""RNNPB core (Kuremoto et al.): model, training, generation, recognition, storage. See docs/rnnpb.md."""
