"""The look map's recipe: the paper's model sized for a 2-core CPU, its heads taught by the look map.

The base of the attention levers (results/look_attention/attention_levers/): `no_look`
(without the look map), `braking` and the `look_agent*` rows derive from it, and
`default` is its `look_agent_straight` row (experiments/default.py).
Deviations from `paper`, each a named field:
  model.image_hw = (88, 200)   the stored frame, no 3x upsampling (the same layers
                               and 48 boxes, scaled to the image): ~8x cheaper steps
  data.source = 'sim'          the simulator's expert in town1, training weathers,
  data.sim.routes              random walks plus one short episode per junction
                               turn and corner in each weather ('random+coverage')
  lr_schedule                  warm-up then cosine decay, peak learning_rate
  num_train_steps              the budget, in steps of batch 64
  dagger.rounds                DAgger rounds on the coverage routes after training
  dagger.takeover_distance     4 m: the model may leave the road for the sidewalk
                               before the expert takes over, so the rounds label
                               the way back (2 m, the road's edge, gave none)
  max_checkpoints_to_keep      every checkpoint of the run (11, 86 MB each: every
                               250 steps, round 2's first step and the last), so
                               one run gives a learning curve; training is unchanged
  attention_loss.look_weight   0.1: KL(target || alpha) on the command's head, the
                               target from each simulator frame's look map (the
                               route near and far ahead, the road user on it;
                               docs/design.md): privileged labels at training time
                               only. Without it (`no_look`) each head collapses onto
                               one box; with it the heads follow the route into
                               turns (results/look_attention/attention_levers/)
  model.conv_impl = 'onednn'   oneDNN's convolutions (`make install` builds them; where
                               it could not, XLA's with a warning): exact to 1e-5, and
                               on a 2-core AVX2 EPYC x1.22 the train step and x1.19
                               inference of XLA's (docs/design.md)
with the look target's shape at the config's defaults (experiments/paper.py):
  attention_loss.look_sharpness = 8.0    box scores (share of a part's cells)^8
  attention_loss.look_agent_share = 0.6  of the target on the road user ahead
  attention_loss.look_far_share = 0.25   of the route's share on its far part,
                                         8-30 m ahead (the rest: 0-8 m)
Adam, batch 64, the box grid, the heads and the steering loss are the paper's.
The look map is privileged ground truth from the simulator, read at training
time only: the model sees the camera frame and the command, as in `paper`.
Data without look maps (CARLA's files) needs look_weight=0 (`no_look`).
"""

from experiments import paper


def get_config(arg=None):
    config = paper.get_config(arg)
    config.model.image_hw = (88, 200)
    config.data.source = "sim"
    config.data.corl2017_dir = "data/sim_town1"
    config.data.dataset_name = "sim_town1"
    config.data.sim.episodes = 60
    config.data.sim.routes = "random+coverage"
    config.data.sim.batch_episodes = 16
    config.learning_rate = 3e-4
    config.lr_schedule = "warmup_cosine"
    config.warmup_steps = 100
    config.final_lr_fraction = 0.05
    config.num_train_steps = 1500
    config.dagger.rounds = 2
    config.dagger.routes = "coverage"
    config.dagger.episodes_per_round = 64
    config.dagger.frames_per_episode = 200
    config.dagger.steps_per_round = 400
    config.dagger.takeover_distance = 4.0
    config.log_every_steps = 10
    config.eval_every_steps = 250
    config.checkpoint_every_steps = 250
    config.max_checkpoints_to_keep = 12
    config.eval_batches = 10
    config.attention_loss.look_weight = 0.1
    config.model.conv_impl = "onednn"
    return config
