"""MAVLink plumbing shared by the SITL plant and the companion.

* :mod:`tpf_offboard.mavlink.frames`: the only place where NED/FRD (MAVLink, PX4) and the
  internal z-up frames (ENU world, FLU body) are converted.
* :mod:`tpf_offboard.mavlink.transport`: asyncio links from pymavlink-style connection strings.
"""
