"""The real-time loop: absolute-deadline scheduling, idle states, loop statistics."""

__all__ = ["loop", "stats"]
