"""Evaluation: offline metrics, the closed-loop CoRL2017 benchmark, attention explanations."""
