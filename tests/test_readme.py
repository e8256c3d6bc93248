"""The README is a door: at most 150 lines, its results table generated from the committed
results, its links alive, and no dated history in it, the docs or the results' READMEs."""

import re
from pathlib import Path

import pytest

from jaxdrive import errors, readme_table

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = [README, *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "results").glob("*/README.md"))]


def test_the_readme_is_at_most_150_lines():
    assert len(README.read_text().splitlines()) <= 150


def test_the_readme_table_is_the_generated_one():
    text = README.read_text()
    assert "<!-- readme-table results/default/corl2017 -->" in text
    assert readme_table.generated(text) == text, "README.md's table is stale: run `make readme-table`"


def test_a_typed_table_is_replaced_by_the_generated_one():
    text = README.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| training"))
    cell = re.search(r"\| (\d+) \(", row)  # the first success %, typed one point off
    wrong = str(int(cell.group(1)) - 1)
    typed = text.replace(row, row[: cell.start(1)] + wrong + row[cell.end(1) :], 1)
    assert typed != text
    assert readme_table.generated(typed) == text


def test_a_missing_results_folder_or_marker_is_one_line(tmp_path):
    with pytest.raises(errors.JaxdriveError, match="no results.json there"):
        readme_table.generated("<!-- readme-table nowhere -->\n<!-- /readme-table -->\n", root=tmp_path)
    with pytest.raises(errors.JaxdriveError, match="no '<!-- readme-table"):
        readme_table.generated("# no table\n")


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_lead_to_files(doc):
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
        if "://" not in target:
            assert (doc.parent / target).exists(), f"{doc.relative_to(ROOT)}: link to {target}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_dated_history(doc):
    text = doc.read_text()
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), f"{doc.relative_to(ROOT)}: a date"
    assert not re.search(r"\b[Ss]ession \d", text), f"{doc.relative_to(ROOT)}: a session"
