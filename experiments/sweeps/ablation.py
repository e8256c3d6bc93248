"""The paper's ablation table: drop each box type in turn, and independent RoI scores."""


def sweep(add):
    add("all", "paper")
    for box_type in ("big_h", "big_v", "medium", "small"):
        add(f"no_{box_type}", f"no_{box_type}")
    add("independent_rois", "independent_rois")
