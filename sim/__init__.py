"""The SITL plant (installed as ``tpf_sim``): a PX4-like MAVLink vehicle around the physics of
:mod:`tpf_offboard.dynamics.plant`, its clock and the ``tpf-sim`` command. The top layer: it uses
tpf_offboard; tpf_offboard never imports it."""
