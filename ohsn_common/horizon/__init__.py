"""Stage II: the PPO policy that picks the MPC horizon from the spatio-temporal graph."""
