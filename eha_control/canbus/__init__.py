"""The rig over CAN: the DBC codec, its end-to-end protection (CRC, counters), the bridge with its sample clock,
its I/O process, the valve guard, and the bus's kernel socket options (receive buffer, the udp_multicast echo
filter)."""

__all__ = ["bridge", "codec", "e2e", "io", "sample_clock", "sockets", "udp_filter", "valve_guard"]
