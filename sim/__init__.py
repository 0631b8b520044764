"""Software-in-the-loop plant: the quadrotor + cable-suspended payload physics and (later) a
MAVLink-speaking autopilot around it."""
