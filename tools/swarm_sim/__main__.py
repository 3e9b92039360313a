"""`python -m tools.swarm_sim` is `swarm-sim`."""
from tools.swarm_sim.cli import main

raise SystemExit(main())
