"""Robot policies: the reactive baselines (ORCA, social force), the robot that stays, the wandering
data-collection robot and the learned baselines (the interface is ohsn_common.interfaces.policy)."""
