"""Evaluation: metrics, baselines, the evaluation runner and its report."""
