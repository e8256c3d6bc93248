"""The paper's Tables 3 and 4 at the CPU recipe without the look map (`experiments/no_look.py`), with seeds.

Every run is the `no_look` recipe (`default` without the look map: 88 x 200, coverage routes, warm-up/cosine
schedule, 2 DAgger rounds, the same collected data) and changes only what its
name says: the variant, the box types, or the seed. Table 4 (attention against
no attention) has SEEDS seeds per variant; the box ablations of Table 3 have
ABLATION_SEEDS seeds each (every ablation's seed 0 first, then its seed 1) and
are compared with `attention`'s seeds on the same episodes.
Runs are listed in the order they are worth training: a sweep stopped part way
has the most useful table first.

RECIPE is where the sweep's recipe differs from `no_look`'s, the same for every
run: DAgger's expert takes over 2 m off the lane (`no_look` lets the model go
4 m off before it does; results/look_attention/levers.md, run G), and the convolutions
are XLA's, as the committed tables were driven (`no_look` has oneDNN's). The same comparison
with the look map is `look_tables`.
"""

from experiments.paper import BOX_TYPES

SEEDS = (0, 1, 2)
ABLATION_SEEDS = (0, 1)
RECIPE = {"dagger.takeover_distance": 2.0, "model.conv_impl": "xla"}


def sweep(add):
    def add_run(name, experiment, **overrides):
        add(name, experiment, **RECIPE, **overrides)

    for seed in SEEDS:
        add_run(f"attention_s{seed}", "no_look", seed=seed)
        add_run(f"no_attention_s{seed}", "no_look", seed=seed, **{"model.variant": "no_attention"})
    for seed in ABLATION_SEEDS:
        for box_type in BOX_TYPES:
            kept = tuple(t for t in BOX_TYPES if t != box_type)
            add_run(f"no_{box_type}_s{seed}", "no_look", seed=seed, **{"model.box_types": kept})
        add_run(f"independent_rois_s{seed}", "no_look", seed=seed, **{"model.variant": "independent_rois"})
