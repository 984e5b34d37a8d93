"""Evaluation: matching, switching and covering trials, experiments over algorithms, plots, human evaluations, robustness and durations."""
