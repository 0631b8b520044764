"""Layer 3: the controllers (transverse feedback linearization, position hold, torque -> rate)
and the flight metrics."""
