"""Named layout of the state vector, in the paper's order (x1..x20, here 0-based).

World frame z-up (ENU-like), body frame FLU with thrust along +b3, as in the paper.
"""

from __future__ import annotations

from typing import Final

#: load position x_l [m], world z-up  (paper x1..x3)
LOAD_POS: Final = slice(0, 3)
#: load velocity v_l [m/s]            (x4..x6)
LOAD_VEL: Final = slice(3, 6)
#: quadrotor position x_q [m]         (x7..x9)
QUAD_POS: Final = slice(6, 9)
#: quadrotor velocity v_q [m/s]       (x10..x12)
QUAD_VEL: Final = slice(9, 12)
#: ZYX Euler angles (roll, pitch, yaw) [rad]   (x13..x15)
EULER: Final = slice(12, 15)
#: body rates Omega [rad/s], body z-up frame   (x16..x18)
RATE: Final = slice(15, 18)
ROLL: Final = 12
PITCH: Final = 13
YAW: Final = 14
#: thrust z1 [N] of the dynamic extension      (x19)
THRUST: Final = 18
#: thrust rate z2 [N/s]                         (x20)
THRUST_RATE: Final = 19

N_PLANT: Final = 18
N_EXTENDED: Final = 20
#: inputs of the plant: (tau1, tau2, tau3 [N m], u_t [N])
N_INPUT: Final = 4
TORQUE: Final = slice(0, 3)
U_THRUST: Final = 3
