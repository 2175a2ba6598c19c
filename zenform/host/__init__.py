"""Processes on this host: the `run` launcher, the robots supervisor, chaos, process faults and the child-process helpers they share."""
