"""Experiment configs: one file per experiment, `get_config(arg)` returns a ConfigDict."""
