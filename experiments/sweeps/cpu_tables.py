"""The paper's Tables 3 and 4 at the CPU recipe (`experiments/default.py`), with seeds.

Every run is the `default` recipe (88 x 200, coverage routes, warm-up/cosine
schedule, 2 DAgger rounds, the same collected data) and changes only what its
name says: the variant, the box types, or the seed. Table 4 (attention against
no attention) has SEEDS seeds per variant; the box ablations of Table 3 have
one seed each and are compared with `attention_s0` on the same episodes.
Runs are listed in the order they are worth training: a sweep stopped part way
has the most useful table first.
"""

from experiments.paper import BOX_TYPES

SEEDS = (0, 1)


def sweep(add):
    for seed in SEEDS:
        add(f"attention_s{seed}", "default", seed=seed)
        add(f"no_attention_s{seed}", "default", seed=seed, **{"model.variant": "no_attention"})
    for box_type in BOX_TYPES:
        kept = tuple(t for t in BOX_TYPES if t != box_type)
        add(f"no_{box_type}_s0", "default", seed=0, **{"model.box_types": kept})
    add("independent_rois_s0", "default", seed=0, **{"model.variant": "independent_rois"})
