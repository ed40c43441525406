"""Learned baselines of Table I, trained in our simulator: DS-RNN and GST-RL."""
