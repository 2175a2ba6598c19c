"""`zenform bench`: the swarm measured against a bare Zenoh loop."""
