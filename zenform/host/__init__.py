"""Processes on this host: the `run` launcher, the robots supervisor, chaos and process faults."""
