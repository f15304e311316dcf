"""Training stages (thin entry points over envs/ and learning/)."""
