"""Sweeps: each module has `sweep(add)`, calling add(run_name, experiment, **overrides).

Overrides are dotted config fields, e.g. add("lr3e-4", "paper", learning_rate=3e-4,
**{"data.augment": True}). `make sweep SWEEP=<module>` trains and evaluates
every run (jaxdrive/sweep.py).
"""
