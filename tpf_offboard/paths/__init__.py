"""Layer 2: the path library (implicit surfaces, along-path coordinate, distance to a path)."""
