"""Layer 4: the mission schema and its validation."""
