"""The paper's Table 4 at the look map's recipe (`experiments/look_attention.py`), with seeds.

Attention (the `look_attention` recipe, its heads taught by the look map at training
time) against no attention (the same recipe, variant 'no_attention', which
has no attention to teach), SEEDS seeds each, the same collected data.
`cpu_tables` is the same comparison without the look map, and with DAgger's
expert taking over 2 m off the lane rather than the default's 4 m.
Runs are listed in the order they are worth training: a sweep stopped part
way has each seed's pair first.
"""

SEEDS = (0, 1, 2)


def sweep(add):
    for seed in SEEDS:
        add(f"attention_s{seed}", "look_attention", seed=seed)
        add(
            f"no_attention_s{seed}", "look_attention", seed=seed,
            **{"model.variant": "no_attention", "attention_loss.look_weight": 0.0},
        )  # fmt: skip
