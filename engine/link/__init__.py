"""The robot link: the wire protocol, the robot-side server and its safety checks, and the
drivers a server moves (sim, physics, ur)."""
