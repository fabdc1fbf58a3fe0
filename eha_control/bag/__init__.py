"""Bag I/O: MCAP files in the ros2 profile, CDR without message objects, metrics of a bag."""

__all__ = ["cdr", "cdr_templates", "mcap_io", "metrics", "peaks"]
