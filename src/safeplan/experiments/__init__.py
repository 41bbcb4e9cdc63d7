"""Experiments: running batches of episodes and summarizing their outcomes."""
