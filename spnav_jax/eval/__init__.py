"""Evaluation: metrics, agents, the batched runner and reports."""
