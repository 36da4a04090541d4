"""ArUco detection and scene registration (the paper's Algorithm 1)."""
