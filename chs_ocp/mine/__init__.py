"""The mine: room-and-pillar layouts, paths with Frenet coordinates, clearances."""
