"""Learning reach policies from the DDP expert: one pipeline whose modules are its concepts."""
