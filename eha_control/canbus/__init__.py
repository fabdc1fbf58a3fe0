"""The rig over CAN: the DBC codec, the bridge, its I/O process and the valve guard."""
