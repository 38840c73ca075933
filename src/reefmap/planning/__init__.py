"""Using the map to fly: clearance of a path above the map's upper bound (`reefmap.planning.clearance`)."""
