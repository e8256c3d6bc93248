"""Writes dummy_data/ (tiny synthetic SeqTrain/ and SeqVal/) for the builder's test.

python -m data_pipelines.corl2017.make_dummy_data
"""

from pathlib import Path

from jaxdrive.data import synthetic

DUMMY_DATA = Path(__file__).parent / "dummy_data"
# (folder, files, frames per file): train 2 x 2 = 4 examples, validation 1 x 2 = 2.
LAYOUT = (("SeqTrain", 2, 2, 0), ("SeqVal", 1, 2, 1))


def main():
    for folder, files, frames, seed in LAYOUT:
        synthetic.write_dataset(
            DUMMY_DATA / folder, files, frames, seed=seed, first_index=0 if folder == "SeqTrain" else 100
        )


if __name__ == "__main__":
    main()
