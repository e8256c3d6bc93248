"""The paper's model and schedule (Cultrera et al. 2020, §3.7; docs/design.md, "The model").

Adam 1e-4, batch 64, 20 epochs, 264 x 600 input, all four box types, one
attention head per command. Every other experiment imports this one and
changes only what it names.

The argument (the text after ':' in --config) drops one box type, for the
ablation of the paper's Table 5:

    --config=experiments/paper.py:drop=big_h    (also experiments/no_big_h.py)
"""

import ml_collections

from jaxdrive.errors import ConfigError
from jaxdrive.models.roi import BOX_TYPES
from jaxdrive.sim.weather import TRAIN_WEATHERS

ARGS = {"drop": BOX_TYPES}  # argument key -> its valid values


def parse_arg(arg):
    """'drop=big_h' -> {'drop': 'big_h'}; None or '' -> {}. Clear errors for anything else."""
    out = {}
    for item in filter(None, (arg or "").split(",")):
        key, sep, value = item.partition("=")
        if not sep or key not in ARGS:
            raise ConfigError(
                f"experiments/paper.py: bad argument {item!r}; expected key=value with "
                f"key one of {sorted(ARGS)}, e.g. 'drop=big_h'"
            )
        if value not in ARGS[key]:
            raise ConfigError(f"experiments/paper.py: {key}={value!r}; valid values are {list(ARGS[key])}")
        if key in out:
            raise ConfigError(f"experiments/paper.py: {key} given twice in {arg!r}")
        out[key] = value
    return out


def get_config(arg=None):
    args = parse_arg(arg)
    c = ml_collections.ConfigDict()
    c.seed = 0

    c.model = ml_collections.ConfigDict()
    # 'attention' (the paper's model), 'no_attention' (whole feature map),
    # 'independent_rois' (one shared logit layer per RoI; ablation).
    c.model.variant = "attention"
    c.model.image_hw = (264, 600)
    c.model.box_types = tuple(t for t in BOX_TYPES if t != args.get("drop"))
    c.model.pool_size = (4, 4)
    c.model.head_sizes = (512, 128, 50, 10)
    # 'float32' (faithful) or 'bfloat16': compute dtype; parameters stay float32.
    c.model.compute_dtype = "float32"
    # Convolution algorithms (jaxdrive/ops/conv.py): 'xla' (XLA's own), 'auto'
    # (measured once per shape, cached on disk), one algorithm, or one per layer.
    c.model.conv_impl = "xla"
    # The RoI pool's gradient (jaxdrive/models/roi.py): 'autodiff' (of the max
    # trees; a tie splits evenly) or 'argmax' (each bin's gradient to its one
    # argmax cell, as torchvision; x1.4 faster pool backward at 264 x 600).
    c.model.roi_grad = "autodiff"
    # Attention levers (docs/design.md, "Attention that follows the scene"); the
    # paper's values turn each off. alpha = softmax(logits / temperature).
    c.model.attention_temperature = 1.0
    # Training only: the chance that a head's most attended box is removed
    # (its weight set to 0, the rest renormalised) for a sample.
    c.model.top_box_dropout = 0.0
    # The backbone's last two 3 x 3 layers: 'valid' (the paper, as every layer) or
    # 'same' (zero-padded by 1, so the feature map keeps layer 3's grid: 8 x 22 at
    # 88 x 200 against 4 x 18, 30 x 72 at 264 x 600 against 26 x 68).
    c.model.tail_padding = "valid"
    # What each head predicts: 'steer' (the paper: throttle and brake come from
    # the speed controller at the cruise speed) or 'steer_throttle_brake' (CIL's
    # three controls from the frame, the command and the measured speed, with
    # CILRS's speed branch: the braking driver, docs/design.md; or
    # 'steer_target_speed', the steer and a target speed for the speed controller).
    c.model.controls = "steer"
    c.model.speed_scale = 40.0  # km/h: the unit of the measured and the predicted speed

    # The braking driver's loss terms beside the paper's steer MSE (weight 1):
    # MSE of throttle and brake, and of the speed branch in units of speed_scale.
    # CIL's and CILRS's ratios (0.5 steer, 0.45 throttle, 0.05 brake, 0.05 speed).
    # controls='steer_target_speed': MSE of the target speed in units of speed_scale.
    c.control_loss = ml_collections.ConfigDict()
    c.control_loss.throttle_weight = 0.9
    c.control_loss.brake_weight = 0.1
    c.control_loss.speed_weight = 0.1
    c.control_loss.target_speed_weight = 1.0
    # A frame whose target-speed label is under slow_below_kmh while the measured speed is not
    # (the expert braking) counts slow_repeat times in the target speed's mean (1: as any frame).
    c.control_loss.slow_repeat = 1.0
    c.control_loss.slow_below_kmh = 5.0

    c.data = ml_collections.ConfigDict()
    # 'corl2017': a folder of CoRL2017 files (corl2017_dir); 'synthetic':
    # small generated files, for smoke runs (see jaxdrive/data_sources.py).
    c.data.source = "corl2017"
    # A folder of CoRL2017-layout HDF5 files (data_*.h5), or one with
    # SeqTrain/ and SeqVal/ inside. Empty: the experiment decides (docs/data.md).
    c.data.corl2017_dir = ""
    # Where built datasets (TFDS array_record shards) go.
    c.data.data_dir = "data/tfds"
    # The name of the dataset built there: corl2017/<dataset_name>, e.g. 'sim_town1'.
    # Empty: 'carla' for the CARLA dataset (SeqTrain/ inside), else the folder's hash name.
    c.data.dataset_name = ""
    c.data.drop_noisy = False  # drop frames recorded under injected steering noise
    c.data.balance_commands = False
    c.data.augment = False  # CIL-style photometric augmentation, on device
    c.data.num_workers = 0
    c.data.validation_fraction = 0.1  # share of files held out when only one folder is given
    c.data.synthetic_files = 4
    c.data.synthetic_frames_per_file = 32
    # source='sim': what the simulator's expert collects (jaxdrive.sim_data).
    c.data.sim = ml_collections.ConfigDict()
    c.data.sim.town = "town1"
    c.data.sim.weathers = TRAIN_WEATHERS
    c.data.sim.episodes = 200
    c.data.sim.files_per_episode = 2
    c.data.sim.frames_per_file = 200
    c.data.sim.batch_episodes = 8
    c.data.sim.seed = 0
    # 'random': random walks over the town's lanes; 'coverage': every junction
    # turn (left, right, straight) and every corner of the town, in each weather,
    # on routes that are never the benchmark's own start/goal pairs.
    c.data.sim.routes = "random"
    c.data.sim.noise_share = 0.2  # share of the time with CIL steering noise injected
    # The random walks' and DAgger rounds' traffic: 'corl2017' (the dynamic tasks')
    # or a NoCrash level, 'regular' or 'dense', with its crossing pedestrians.
    c.data.sim.traffic = "corl2017"
    # The expert's speed on a clear road (km/h), in collection and DAgger, and the speed a
    # steer-only model's speed controller holds in the closed loop: 10, CARLA 0.8's
    # CoRL2017 agents'. A braking driver may cruise faster (NoCrash's agents do).
    c.data.sim.cruise_speed = 10.0
    # The look maps also carry the sidewalk and the lane markings ahead (sim.look.look_map's
    # ground codes), for a look target of the straight head (attention_loss.straight_ground_share).
    c.data.sim.look_ground = False

    # DAgger (Ross et al. 2011): after training, the model drives while the
    # expert labels every state it visits; the labelled frames join the data
    # and training goes on. rounds=0 (the paper) turns it off.
    c.dagger = ml_collections.ConfigDict()
    c.dagger.rounds = 0
    c.dagger.episodes_per_round = 48
    c.dagger.frames_per_episode = 400
    # Share of the steps the expert drives in round 1 (0: the model alone);
    # multiplied by expert_share_decay every further round.
    c.dagger.expert_share = 0.5
    c.dagger.expert_share_decay = 0.5
    # The expert also takes over while the car is this far (m) off its lane
    # centre, so a round records recoveries rather than crashes.
    c.dagger.takeover_distance = 2.0
    c.dagger.steps_per_round = 500
    # Where the model drives: 'random' walks, or 'coverage' (junction turns and corners).
    c.dagger.routes = "random"

    c.batch_size = 64
    c.learning_rate = 1e-4
    # The attention logit layer's learning rate, as a multiple of learning_rate.
    c.attention_lr_scale = 1.0
    # Terms added to the steering loss, over every head on every frame:
    # balance_weight * (log R - H(batch-mean alpha)), the load balance of
    # mixture-of-experts routers; entropy_weight * (max(0, entropy_floor - H(alpha))^2
    # + max(0, H(alpha) - entropy_ceiling)^2), a ceiling of 0 being none.
    c.attention_loss = ml_collections.ConfigDict()
    c.attention_loss.balance_weight = 0.0
    c.attention_loss.entropy_weight = 0.0
    c.attention_loss.entropy_floor = 0.0
    c.attention_loss.entropy_ceiling = 0.0
    c.attention_loss.look_weight = 0.0  # KL to the simulator's look map (training only)
    c.attention_loss.look_sharpness = 8.0
    c.attention_loss.look_agent_share = 0.6
    c.attention_loss.look_far_share = 0.25
    c.attention_loss.turn_far_share = -1.0  # on turn-command frames; -1: look_far_share
    c.attention_loss.look_agent_repeat = 1.0  # a frame with the road user on the route, in the mean
    # search_weight * KL(t || alpha) of the left and right heads on follow-lane frames, t the
    # look target with search_far_share of the route's share on its far part (training only),
    # sharpened by search_sharpness (-1: look_sharpness).
    c.attention_loss.search_weight = 0.0
    c.attention_loss.search_far_share = 0.5
    c.attention_loss.search_sharpness = -1.0
    # On straight-command frames, this share of the look target on the right sidewalk and the
    # lane markings (losses.ground_target; needs data.sim.look_ground), the paper's claim (d).
    c.attention_loss.straight_ground_share = 0.0
    # 'constant' (the paper) or 'warmup_cosine': linear warm-up over warmup_steps,
    # then cosine decay to learning_rate * final_lr_fraction at the last step.
    c.lr_schedule = "constant"
    c.warmup_steps = 0
    c.final_lr_fraction = 0.0
    c.num_epochs = 20
    c.num_train_steps = -1  # > 0 overrides num_epochs
    c.log_every_steps = 50
    c.eval_every_steps = 1000
    c.checkpoint_every_steps = 1000
    c.max_checkpoints_to_keep = 3
    # False (faithful): a NaN/Inf loss stops training, naming the step and files.
    c.skip_nonfinite_batches = False
    # Data parallel over all devices: replicated Adam state (False) or split along 'data'.
    c.shard_optimizer_state = False
    c.eval_batches = 20  # validation batches per evaluation (-1: the whole split)
    return c
