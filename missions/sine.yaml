# The paper's Sec. V scenario: a sine path at 10 m, 1 m/s along x, heading pi/4,
# payload starting 10.1 m off the path, cable 1 m, Table I vehicle.
name: sine
description: Paper Sec. V - non-closed sine curve lambda -> (lambda, sin lambda, 10)
vehicle:
  cable_length_m: 1.0        # m
path:
  type: sine                 # s = (y - sin x, z - 10), along = x   (eq. 23)
  amplitude_m: 1.0
  wavenumber_rad_m: 1.0
  height_m: 10.0
  x_range_m: [-5.0, 60.0]
reference:
  mode: speed
  speed: 1.0                 # m/s of x (eta2 reference)
  heading_deg: 45.0          # pi/4 (mu1 reference)
start:
  load_position_m: [0.0, -10.1, 10.0]
  yaw_deg: 0.0
poles:                       # closed-loop poles [1/s] of each chain (pole placement)
  xi:   [-3.0, -3.5, -4.0, -4.5, -5.0, -5.5]
  zeta: [-3.0, -3.5, -4.0, -4.5, -5.0, -5.5]
  eta:  [-2.0, -2.5, -3.0, -3.5, -4.0]       # speed mode: eta2..eta6
  mu:   [-2.0, -3.0]
integral:                    # integral action on xi1, zeta1 against model mismatch
  enabled: true
  poles: [-1.0, -1.0]
  # on a link whose one-way delay is at most 10 ms (lockstep, a wired or local link) the
  # law starts with these faster poles; a slower link, or one not yet measured, keeps the above
  fast_link_poles: [-3.0, -3.0]
  fast_link_max_delay_ms: 10.0
shaping:                     # smooth approach to the path and speed ramp
  max_accel_mps2: 1.0
  min_duration_s: 2.0
control_rate_hz: 200
duration_s: 40
