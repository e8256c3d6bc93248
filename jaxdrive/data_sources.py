"""Where an experiment's CoRL2017-layout files come from: `config.data.source`.

  'corl2017'  a user's folder, `config.data.corl2017_dir` (the CARLA dataset)
  'synthetic' small generated files (jaxdrive.data.synthetic), for smoke runs
  'sim'       collected in jaxdrive.sim by the expert (`jaxdrive.sim_data`);
              `config.data.sim` says which town, weathers, routes and how much
Generated data goes to `corl2017_dir` when it is set, else under the work
directory; collection resumes where an interrupted one stopped, and holds
the folder's lock (`folder_lock`): one process writes a folder at a time. The
coverage routes of `data.sim.routes='random+coverage'` go to a second folder
beside it (`<folder>_coverage`).

This module sits above both the simulator and the dataset format: it is the
one place that decides, and it returns folders, leaving the config as it was.
"""

from pathlib import Path

from jaxdrive import folder_lock, sim_data
from jaxdrive.data import corl2017, synthetic

SOURCES = ("corl2017", "synthetic", "sim")
SIM_ROUTES = ("random", "coverage", "random+coverage")


def data_folder(config, workdir):
    """The experiment's first data folder (where generated data goes)."""
    source = config.data.get("source", "corl2017")
    if source == "corl2017":
        return Path(config.data.corl2017_dir)
    return Path(config.data.corl2017_dir or Path(workdir) / f"{source}_data")


def folders(config, workdir):
    """The experiment's data folders, whether or not they exist yet."""
    folder = data_folder(config, workdir)
    if config.data.get("source", "corl2017") != "sim":
        return [folder]
    routes = config.data.sim.get("routes", "random")
    if routes != "random+coverage":
        return [folder]
    return [folder, coverage_folder(folder)]


def coverage_folder(folder):
    return Path(folder).with_name(Path(folder).name + "_coverage")


def prepare(config, workdir):
    """Makes sure the experiment's files exist; returns their folders [Path, ...]."""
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
        return [Path(config.data.corl2017_dir)]
    folder = data_folder(config, workdir)
    if source == "synthetic":
        with folder_lock.writer(folder, "writing synthetic files"):
            if not list(folder.glob(corl2017.FILE_GLOB)):
                synthetic.write_dataset(
                    folder,
                    num_files=config.data.synthetic_files,
                    frames_per_file=config.data.synthetic_frames_per_file,
                    seed=config.seed,
                )
        return [folder]
    return _collect_sim(config.data.sim, folders(config, workdir))


def _collect_sim(sim, out):
    """Collects the random-walk and coverage episodes into `out`, the folders of `folders()`."""
    routes = sim.get("routes", "random")
    if routes not in SIM_ROUTES:
        raise ValueError(f"config.data.sim.routes={routes!r}: expected one of {SIM_ROUTES}")
    kw = dict(
        town=sim.town,
        weathers=tuple(sim.weathers),
        seed=sim.seed,
        frames_per_file=sim.frames_per_file,
        batch_size=sim.batch_episodes,
        noise_share=sim.get("noise_share", sim_data.sim_collect.NOISE_SHARE),
        cruise_speed=sim.get("cruise_speed"),
        look_ground=bool(sim.get("look_ground", False)),
    )
    if routes != "coverage":
        traffic = sim.get("traffic", "corl2017")
        with folder_lock.writer(out[0], f"collecting {sim.episodes} episodes in {sim.town}"):
            sim_data.collect(
                out[0], sim.episodes, files_per_episode=sim.files_per_episode, traffic=traffic, **kw
            )
    if routes != "random":
        with folder_lock.writer(out[-1], f"collecting the coverage episodes of {sim.town}"):
            sim_data.collect(out[-1], 0, files_per_episode=1, routes="coverage", **kw)
    return out
