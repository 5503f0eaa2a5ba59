"""The Q-learning coordinator (`palro coordinator`): composes learned primitives into complex
behaviours from a person's good/bad (section 2.2 of the paper)."""
