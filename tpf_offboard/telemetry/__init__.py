"""Telemetry: message schemas, key expressions, Zenoh publishing and subscribing, ``tpf-echo``."""
