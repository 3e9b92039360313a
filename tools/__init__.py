"""Developer and simulation tools: swarm-sim and benchmarks."""
