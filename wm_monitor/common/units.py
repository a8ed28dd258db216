"""Unit constants used across layers (defined once)."""
SECONDS_PER_HOUR = 3600.0
NANOSECONDS_PER_SECOND = 1_000_000_000
