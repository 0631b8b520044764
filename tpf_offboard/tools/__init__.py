"""Layer 5: tools around flights: the UDP fault proxy and ``tpf-echo``."""
