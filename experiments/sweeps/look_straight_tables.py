"""Attention against no attention on the look levers' recipe, with seeds: `look_agent_straight`, its controls.

Each seed trains three runs on the same collected frames: `look_agent_straight`
(the look map with its ground codes, the straight head's target on them),
`look_grid_no_attention` (its recipe and padded tail with no attention) and
`look_data_no_attention` (no attention on the paper's 4 x 18 tail). Runs are
listed in the order they are worth training: a sweep stopped part way has each
seed's three first. Driven on the first three routes of every cell
(`make sweep SWEEP=look_straight_tables ARGS="--episodes=3"`) it is the
three-seed form of the comparison in results/look_attention/attention_levers/.
"""

SEEDS = (0, 1, 2)
RUNS = (
    ("attention", "look_agent_straight"),
    ("no_attention", "look_grid_no_attention"),
    ("no_attention_valid_tail", "look_data_no_attention"),
)


def sweep(add):
    for seed in SEEDS:
        for name, experiment in RUNS:
            add(f"{name}_s{seed}", experiment, seed=seed)
