"""Parameter studies run by `reachset sweep`: 1-DOF joints and n-DOF braking."""
