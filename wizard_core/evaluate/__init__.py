"""Evaluation: baselines, offline action error, closed-loop LIBERO rollouts, tables."""
