"""The corl2017 TFDS dataset; importing this package registers it with TFDS."""

from data_pipelines.corl2017.corl2017_dataset_builder import (
    CARLA,
    BadFilesError,
    Builder,
    Corl2017Config,
    check_name,
    config_for,
    dataset_dir,
    load_example_index,
    prepare,
    source_config,
    split_files,
)

__all__ = [
    "CARLA",
    "BadFilesError",
    "Builder",
    "Corl2017Config",
    "dataset_dir",
    "load_example_index",
    "prepare",
    "check_name",
    "config_for",
    "source_config",
    "split_files",
]
