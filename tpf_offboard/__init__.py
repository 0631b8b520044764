"""tpf-offboard: path following of a cable-suspended payload under a quadrotor.

Implements the dynamic transverse feedback linearization of Akhtar et al.,
"Path Following of a Quadrotor with a Cable-Suspended Payload".
"""

__version__ = "0.1.0"
