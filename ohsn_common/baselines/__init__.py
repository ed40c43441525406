"""Robot policies: the common interface and the reactive baselines (ORCA, social force)."""
