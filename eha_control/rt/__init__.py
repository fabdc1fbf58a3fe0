"""The real-time loop: absolute-deadline scheduling, idle states, loop statistics."""
