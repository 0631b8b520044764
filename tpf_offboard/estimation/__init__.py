"""Layer 3: the estimator of the vehicle and payload state."""
