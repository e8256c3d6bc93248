"""Where an experiment's CoRL2017-layout files come from: `config.data.source`.

  'corl2017'  a user's folder, `config.data.corl2017_dir` (SPEC §3)
  'synthetic' small generated files (jaxdrive.data.synthetic), for smoke runs
  'sim'       collected from jaxdrive.sim by the expert (town1, the four training
              weathers, noise injection), `config.data.sim` sizes the collection
Generated data goes to `corl2017_dir` when it is set, else under the work
directory; collection resumes where an interrupted one stopped.
"""

from pathlib import Path

from jaxdrive.data import corl2017, synthetic

SOURCES = ("corl2017", "synthetic", "sim")


def prepare(config, workdir):
    """Makes sure the experiment's files exist; returns the config with corl2017_dir set."""
    source = config.data.get("source", "corl2017")
    if source not in SOURCES:
        raise ValueError(f"config.data.source={source!r}: expected one of {SOURCES}")
    if source == "corl2017":
        if not config.data.corl2017_dir:
            raise ValueError(
                "No training data configured: config.data.corl2017_dir is empty. Point it at a "
                "folder of CoRL2017 HDF5 files (data_*.h5, or SeqTrain/ and SeqVal/ inside), e.g. "
                "make train ARGS='--config.data.corl2017_dir=/data/CORL2017ImitationLearningData'"
            )
        return config
    folder = Path(config.data.corl2017_dir or Path(workdir) / f"{source}_data")
    if source == "synthetic":
        if not list(folder.glob(corl2017.FILE_GLOB)):
            synthetic.write_dataset(
                folder,
                num_files=config.data.synthetic_files,
                frames_per_file=config.data.synthetic_frames_per_file,
                seed=config.seed,
            )
    else:
        from jaxdrive.sim import collect

        sim = config.data.sim
        collect.collect(
            folder,
            episodes=sim.episodes,
            town=sim.town,
            weathers=tuple(sim.weathers),
            seed=sim.seed,
            frames_per_file=sim.frames_per_file,
            files_per_episode=sim.files_per_episode,
            batch_size=sim.batch_episodes,
        )
    config = config.copy_and_resolve_references()
    with config.unlocked():
        config.data.corl2017_dir = str(folder)
    return config
