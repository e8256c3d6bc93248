"""Offline metrics: steering loss (MSE) and mean absolute error on a split, per command head
(and a braking model's mean absolute throttle, brake and speed-branch errors)."""

import functools

import jax
import numpy as np

from jaxdrive import commands as commands_lib
from jaxdrive import losses


def make_eval_fn(predictor):
    """jit(eval_step) for a model: (params, device batch) -> per-sample errors."""
    return jax.jit(functools.partial(losses.eval_step, predictor))


def evaluate_offline(eval_fn, params, batches, max_batches=-1):
    """Loss (MSE) and mean absolute steering error, per command head and overall."""
    se, ae, head, controls = [], [], [], {}
    for i, batch in enumerate(batches):
        if 0 <= max_batches <= i:
            break
        out = jax.device_get(eval_fn(params, losses.device_batch(batch)))
        se.append(out["se"]), ae.append(out["ae"]), head.append(out["head"])
        for name in ("ae_throttle", "ae_brake", "ae_target_speed", "ae_speed"):
            if name in out:
                controls.setdefault(name, []).append(out[name])
    if not se:
        return {}
    se, ae, head = map(np.concatenate, (se, ae, head))
    result = {"loss": float(se.mean()), "mae": float(ae.mean()), "frames": int(se.size)}
    for name, values in controls.items():
        result[f"mae_{name[3:]}"] = float(np.concatenate(values).mean())
    for h, name in enumerate(commands_lib.HEAD_NAMES):
        sel = head == h
        if sel.any():
            result[f"loss_{name}"] = float(se[sel].mean())
            result[f"mae_{name}"] = float(ae[sel].mean())
            result[f"frames_{name}"] = int(sel.sum())
    return result
