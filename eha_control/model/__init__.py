"""The EHA model: parameters and equations (6)-(7), shared by the simulator and the controller."""

__all__ = ["eha"]
