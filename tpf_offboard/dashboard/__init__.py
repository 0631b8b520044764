"""Live web dashboard (``tpf-dashboard``): Zenoh subscriber, aggregation, aiohttp server, page."""
