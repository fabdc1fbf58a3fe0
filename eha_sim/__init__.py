"""eha_sim: the EHA plant model (7) with disturbance (6), and a CAN rig emulator."""

__all__ = ["kernel", "plant", "rig_emulator", "simulate"]
