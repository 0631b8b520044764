# Quanser QDrone with a cable-suspended payload: Table I of the paper.
# Every value carries its unit in the key name and in the comment.
quad_mass_kg: 0.85          # kg, m_q
payload_mass_kg: 0.13       # kg, m_l
inertia_kg_m2: [0.01, 0.0082, 0.0148]   # kg m^2, diag(J_x, J_y, J_z), body axes
cable_length_m: 1.0         # m, L (Sec. V uses 1 m, the experiment of Sec. VI 0.4 m)
gravity_m_s2: 9.81          # m/s^2, g
max_thrust_n: 16.0          # N, QDrone thrust limit (Sec. VI)
max_torque_nm: 0.8          # N m, QDrone torque limit per axis (Sec. VI)
