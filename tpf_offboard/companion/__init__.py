"""The companion: MAVLink I/O, the mission runner and the control loop around the estimator and
the transverse controller."""
