"""zenform: anonymous-robot formation control as a real multi-process swarm over Zenoh."""

__version__ = "0.1.0"
