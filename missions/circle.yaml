# The paper's Sec. VI experiment: a circle of radius 1 m at 0.3 m above the ground, cable 0.4 m,
# QDrone limits 16 N thrust and 0.8 N m torque. Offline, the payload starts hanging beside the
# path; in SITL the mission starts on the ground with a slack cable (take-off and lift first).
name: circle
description: Paper Sec. VI - circle, radius 1 m at 0.3 m, cable 0.4 m
vehicle:
  cable_length_m: 0.4        # m
  max_thrust_n: 16.0         # N
  max_torque_nm: 0.8         # N m
path:
  type: circle               # s = ((r^2 - R^2)/(2R), z - h), along = R * angle (arc length)
  radius_m: 1.0
  height_m: 0.3
  center_m: [0.0, 0.0]
reference:
  mode: speed
  speed: 0.5                 # m/s along the circle, counter-clockwise seen from above
  heading_deg: 0.0
start:
  load_position_m: [1.3, 0.0, 0.6]
  yaw_deg: 0.0
poles:                       # closed-loop poles [1/s] of each chain (pole placement)
  xi:   [-3.0, -3.5, -4.0, -4.5, -5.0, -5.5]
  zeta: [-3.0, -3.5, -4.0, -4.5, -5.0, -5.5]
  eta:  [-2.0, -2.5, -3.0, -3.5, -4.0]       # speed mode: eta2..eta6
  mu:   [-2.0, -3.0]
integral:
  enabled: true
  poles: [-1.0, -1.0]
  # on a link whose one-way delay is at most 10 ms (lockstep, a wired or local link) the
  # law starts with these faster poles; a slower link, or one not yet measured, keeps the above
  fast_link_poles: [-3.0, -3.0]
  fast_link_max_delay_ms: 10.0
shaping:
  max_accel_mps2: 1.0
  min_duration_s: 2.0
control_rate_hz: 200
duration_s: 40
