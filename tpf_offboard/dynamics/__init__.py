"""Layer 1: the dynamics (one casadi source, ``models``), the simulated plant built on it,
disturbances and sensor noise."""
