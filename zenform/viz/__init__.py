"""Foxglove views of a swarm: the scene and plot channels (`scene`), the live server (`live`)."""
