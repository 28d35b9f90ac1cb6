"""Evaluation: the baselines' framework, the simulated-clock benchmark and its report."""
