"""The simulated world: robot, humans (ORCA or recorded), sensing, scenarios, metrics."""
