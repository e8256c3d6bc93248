"""The README's results table, generated from a committed `results.json`, never typed.

    python -m jaxdrive.readme_table [--readme=README.md] [--check]
    make readme-table

README.md marks the table's place with two comments; the first names the
evaluation folder (its `results.json`, read through `jaxdrive.workdir`) it is
made from:

    <!-- readme-table results/default/corl2017 -->
    ...
    <!-- /readme-table -->

`update` rewrites what lies between them; `--check` fails when it differs.
"""

import re
from pathlib import Path

from jaxdrive import errors, workdir
from jaxdrive.evaluation import paper_results
from jaxdrive.sim.scenarios import TASKS
from jaxdrive.sim.weather import NEW_WEATHERS, TRAIN_WEATHERS

ROOT = Path(__file__).resolve().parent.parent
_MARKERS = re.compile(
    r"(<!-- readme-table (?P<source>\S+) -->\n)(?P<table>.*?)(<!-- /readme-table -->)", re.S
)


def _weathers(numbers):
    return ", ".join(str(n) for n in numbers)


CONDITION_ROWS = {
    "training": f"training (town1; weathers {_weathers(TRAIN_WEATHERS)})",
    "new_weather": f"new weather (town1; {_weathers(NEW_WEATHERS)})",
    "new_town": f"new town (town2; {_weathers(TRAIN_WEATHERS)})",
    "new_town_weather": f"new town and weather (town2; {_weathers(NEW_WEATHERS)})",
}


def table(results):
    """Markdown lines: success % per condition and task, the paper's CARLA number in brackets.

    results: a suite's results summary (`results.json`). A cell under the
    paper's number is bold.
    """
    paper = paper_results.TABLE_4[results.get("variant", "attention")]
    titles = [paper_results.TASK_TITLES[t] for t in TASKS]
    lines = ["| condition | " + " | ".join(titles) + " |", "| --- |" + " --- |" * len(TASKS)]
    for condition in paper_results.CONDITIONS:
        cells = []
        for task in TASKS:
            ours, theirs = results["conditions"][condition][task]["success"], paper[condition][task]
            text = f"{ours:.0f}"
            cells.append(f"**{text}** ({theirs})" if round(ours) < theirs else f"{text} ({theirs})")
        lines.append(f"| {CONDITION_ROWS[condition]} | " + " | ".join(cells) + " |")
    average = paper_results.TABLE_3_AVERAGE[results.get("variant", "attention")]
    lines += [
        "",
        f"Success % per condition and task over {len(results['episodes']):,} episodes, "
        f"step {results['step']}; average {results['average_success']:.0f}% "
        f"(in brackets and on average, {average}%: the paper's model in CARLA).",
    ]
    return lines


def generated(text, root=ROOT):
    """`text` (a README) with every marked table made again from its results file."""

    def make(match):
        out_dir = Path(root) / match["source"]
        results = workdir.read_results(out_dir)
        if not results:
            raise errors.JaxdriveError(f"README table: {out_dir}: no results.json there")
        return match.group(1) + "\n".join(table(results)) + "\n" + match.group(4)

    out, count = _MARKERS.subn(make, text)
    if not count:
        raise errors.JaxdriveError("README table: no '<!-- readme-table <eval folder> -->' marker")
    return out


def main(argv):
    from absl import flags

    del argv
    readme = Path(flags.FLAGS.readme)
    text = readme.read_text()
    new = generated(text)
    if flags.FLAGS.check:
        if new != text:
            raise errors.JaxdriveError(f"{readme}: its results table is stale; run `make readme-table`")
        return
    if new != text:
        readme.write_text(new)
        print(f"{readme}: table written")


if __name__ == "__main__":
    from absl import flags

    flags.DEFINE_string("readme", str(ROOT / "README.md"), "The README whose marked table to write.")
    flags.DEFINE_bool("check", False, "Fail if the table differs from the generated one; write nothing.")
    errors.run(main)
