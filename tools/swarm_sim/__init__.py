"""The simulated world and hardware behind swarm-sim: ground, camera, routes, autopilot, truth, report."""
