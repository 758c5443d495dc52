"""notebooks/reproduce_paper.ipynb runs top to bottom on a smoke reproduction and shows every table and plot."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.test_reproduce import smoke_output

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "reproduce_paper.ipynb"


def execute(notebook: Path, out: Path, cwd: Path):
    nbclient = pytest.importorskip("nbclient")
    nbformat = pytest.importorskip("nbformat")
    pytest.importorskip("ipykernel")
    nb = nbformat.read(notebook, as_version=4)
    old = os.environ.get("FLIGHTRL_REPRODUCE_DIR")
    os.environ["FLIGHTRL_REPRODUCE_DIR"] = str(out)  # the kernel inherits this process's environment
    try:
        # "python3" is ipykernel's own spec: jupyter_client runs it with this interpreter (sys.executable).
        nbclient.NotebookClient(nb, kernel_name="python3", timeout=120, resources={"metadata": {"path": str(cwd)}}).execute()
    finally:
        if old is None:
            os.environ.pop("FLIGHTRL_REPRODUCE_DIR")
        else:
            os.environ["FLIGHTRL_REPRODUCE_DIR"] = old
    return nb


def outputs(nb, mime: str) -> list[str]:
    return [o["data"][mime] for c in nb.cells if c.cell_type == "code" for o in c.outputs
            if o.output_type in ("display_data", "execute_result") and mime in o.get("data", {})]


@pytest.mark.slow
def test_the_notebook_shows_every_table_and_plot_of_a_reproduction(tmp_path_factory, tmp_path):
    out = smoke_output(tmp_path_factory)
    nb = execute(NOTEBOOK, out, tmp_path)
    markdown = "\n".join(outputs(nb, "text/markdown"))
    for n in (6, 7, 8, 11, 12, 13):
        assert f"### Table {n}:" in markdown
    assert markdown.count("### Generalisation") == 2
    assert "## Outcome against the paper" in markdown
    images = outputs(nb, "image/png")
    assert len(images) == len(list((out / "plots").glob("*.png"))) == 6 + 3  # one per table, one per interference
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "Spearman" in text and "0 failed" in text


@pytest.mark.slow
def test_the_notebook_says_how_to_make_a_missing_folder(tmp_path):
    nbclient = pytest.importorskip("nbclient")
    with pytest.raises(nbclient.exceptions.CellExecutionError, match="run `flightrl reproduce"):
        execute(NOTEBOOK, tmp_path / "nothing_here", tmp_path)
