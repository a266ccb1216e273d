"""The MCAP recorder: the writer, its counters, its own bus, its node and node process."""
