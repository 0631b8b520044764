# A climbing helix: radius 1 m, 1 m per turn from 1 m up, 3.5 turns, cable 0.5 m.
name: helix
description: Helix, radius 1 m, climbing 1 m per turn
vehicle:
  cable_length_m: 0.5        # m
path:
  type: helix                # s = radial and tangential offsets in the frame turned by th(z)
  radius_m: 1.0
  climb_per_turn_m: 1.0
  start_height_m: 1.0
  turns: 3.5
  center_m: [0.0, 0.0]
reference:
  mode: speed
  speed: 0.5                 # m/s of arc length
  heading_deg: 0.0
start:
  load_position_m: [1.15, 0.0, 1.0]
  yaw_deg: 0.0
poles:
  xi:   [-3.0, -3.5, -4.0, -4.5, -5.0, -5.5]
  zeta: [-3.0, -3.5, -4.0, -4.5, -5.0, -5.5]
  eta:  [-2.0, -2.5, -3.0, -3.5, -4.0]
  mu:   [-2.0, -3.0]
integral:
  enabled: true
  poles: [-1.0, -1.0]
  # on a link whose one-way delay is at most 10 ms (lockstep, a wired or local link) the
  # law starts with these faster poles; a slower link, or one not yet measured, keeps the above
  fast_link_poles: [-3.0, -3.0]
  fast_link_max_delay_ms: 10.0
control_rate_hz: 200
duration_s: 40
