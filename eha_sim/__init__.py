"""eha_sim: the EHA plant model (7) with disturbance (6), and a CAN rig emulator; the output-error
identification's window simulation (shooting)."""

__all__ = ["kernel", "plant", "rig_emulator", "shooting", "simulate"]
