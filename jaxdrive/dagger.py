"""DAgger rounds inside training (Ross et al. 2011): when each starts and what it reads.

Training runs `base_steps` on the experiment's data. Then, for each round
k = 1..rounds: the current model drives in the simulator (the expert taking
over a share of the steps, expert_share * expert_share_decay^(k-1), and
whenever the car leaves its lane), the expert labels every state visited,
the frames are written as CoRL2017-layout files to workdir/dagger/round_k,
and training goes on for steps_per_round steps on all data so far. Phase k
is the stretch of training that reads rounds 1..k.

A run killed during a round restarts from the checkpoint written at the
round's first step and collects the same files again (or only the missing
ones): a round is a function of the parameters at that step.
"""

import dataclasses
from pathlib import Path

from jaxdrive import folder_lock, sim_data


@dataclasses.dataclass(frozen=True)
class Rounds:
    """The DAgger schedule of a run: rounds=0 is plain behaviour cloning."""

    base_steps: int
    steps_per_round: int
    count: int
    root: Path

    @property
    def total_steps(self):
        return self.base_steps + self.count * self.steps_per_round

    def start(self, k):
        """First step of phase k (rounds 1..k in the data), k >= 1."""
        return self.base_steps + (k - 1) * self.steps_per_round

    def phase_at(self, step):
        """The phase a checkpoint at `step` was trained in: rounds that started before it."""
        return sum(self.start(k) < step for k in range(1, self.count + 1))

    def starts_at(self, step, phase):
        """True when round phase + 1 must be collected before training step `step`."""
        return phase < self.count and step == self.start(phase + 1)

    def folder(self, k):
        return self.root / f"round_{k:02d}"

    def folders(self, phase):
        return [self.folder(k) for k in range(1, phase + 1)]


def rounds_of(config, workdir, base_steps):
    d = config.get("dagger", None)
    count = int(d.rounds) if d is not None else 0
    if count < 0:
        raise ValueError(f"config.dagger.rounds={count}: expected 0 or more")
    steps = int(d.steps_per_round) if count else 0
    if count and steps <= 0:
        raise ValueError(f"config.dagger.steps_per_round={steps}: expected a positive number")
    return Rounds(int(base_steps), steps, count, Path(workdir) / "dagger")


def expert_share(config, k):
    d = config.dagger
    return float(d.expert_share) * float(d.expert_share_decay) ** (k - 1)


def collect_round(config, rounds, k, predictor, params, progress=True):
    """Writes round k's files with the model `params`; returns the paths written."""
    d, sim = config.dagger, config.data.sim
    with folder_lock.writer(rounds.folder(k), f"collecting DAgger round {k}"):
        return sim_data.dagger_round(
            rounds.folder(k),
            predictor,
            params,
            round_index=k,
            episodes=int(d.episodes_per_round),
            frames_per_episode=int(d.frames_per_episode),
            expert_share=expert_share(config, k),
            takeover_distance=float(d.takeover_distance),
            town=sim.town,
            weathers=tuple(sim.weathers),
            seed=int(config.seed),
            batch_size=int(sim.batch_episodes),
            routes=d.get("routes", "random"),
            progress=progress,
            traffic=sim.get("traffic", "corl2017"),
            cruise_speed=sim.get("cruise_speed"),
            look_ground=bool(sim.get("look_ground", False)),
        )
