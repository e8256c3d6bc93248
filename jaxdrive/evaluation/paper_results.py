"""The paper's own numbers (CARLA, CoRL2017 benchmark), printed beside ours for reference.

Success rates in percent, from Cultrera et al. 2020, Table 4 (per condition),
Table 3 (average) and the ablation table (Town1, 300 episodes).
"""

from jaxdrive.sim.scenarios import TASKS

TASK_TITLES = dict(zip(TASKS, ("Straight", "One turn", "Navigation", "Nav. dynamic"), strict=True))
CONDITIONS = ("training", "new_weather", "new_town", "new_town_weather")
CONDITION_TITLES = {
    "training": "Training conditions",
    "new_weather": "New weather",
    "new_town": "New town",
    "new_town_weather": "New weather and new town",
}

# condition -> task -> success %, for 'attention' (Ours) and 'no_attention' (Ours no Att.).
TABLE_4 = {
    "attention": {
        "training": {"straight": 100, "one_turn": 95, "navigation": 91, "navigation_dynamic": 89},
        "new_weather": {"straight": 100, "one_turn": 100, "navigation": 92, "navigation_dynamic": 92},
        "new_town": {"straight": 99, "one_turn": 79, "navigation": 53, "navigation_dynamic": 40},
        "new_town_weather": {"straight": 100, "one_turn": 88, "navigation": 67, "navigation_dynamic": 56},
    },
    "no_attention": {
        "training": {"straight": 100, "one_turn": 91, "navigation": 80, "navigation_dynamic": 79},
        "new_weather": {"straight": 100, "one_turn": 96, "navigation": 76, "navigation_dynamic": 72},
        "new_town": {"straight": 94, "one_turn": 37, "navigation": 25, "navigation_dynamic": 18},
        "new_town_weather": {"straight": 92, "one_turn": 52, "navigation": 52, "navigation_dynamic": 36},
    },
}
TABLE_3_AVERAGE = {"attention": 84, "no_attention": 69}

# Ablation table: column -> task -> success % (Town1).
ABLATION = {
    "all": {"straight": 100, "one_turn": 97, "navigation": 91, "navigation_dynamic": 91},
    "no_big_h": {"straight": 100, "one_turn": 92, "navigation": 86, "navigation_dynamic": 88},
    "no_big_v": {"straight": 95, "one_turn": 95, "navigation": 84, "navigation_dynamic": 81},
    "no_medium": {"straight": 95, "one_turn": 90, "navigation": 83, "navigation_dynamic": 83},
    "no_small": {"straight": 100, "one_turn": 95, "navigation": 86, "navigation_dynamic": 88},
    "independent_rois": {"straight": 100, "one_turn": 47, "navigation": 45, "navigation_dynamic": 39},
}
