"""Shared fixtures: small experiment configs and CoRL2017-layout files made on the spot."""

import pytest

# Importing jaxdrive sets the XLA flags `make train` uses, before JAX starts (jaxdrive.runtime).
from experiments import smoke
from jaxdrive.data import synthetic


@pytest.fixture
def smoke_config():
    """The smoke experiment (88 x 200 input, batch 8), unlocked copy."""
    return smoke.get_config()


@pytest.fixture
def corl2017_folder(tmp_path):
    """Three CoRL2017-layout files of 16 frames each."""
    folder = tmp_path / "corl2017"
    synthetic.write_dataset(folder, num_files=3, frames_per_file=16, seed=1)
    return folder
