"""The notebooks under notebooks/ run top to bottom without a cell error (nbclient).

Each notebook is executed in a fresh kernel of this interpreter, from the notebooks folder, with
the Agg backend; a cell that raises fails the test with the cell's traceback. The quickstart's
``scores`` cell (tagged) is read back and checked: the solve produced finite scores.
"""

from __future__ import annotations

import ast
import math
import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT_S = 900


def _execute(path: Path):
    nb = nbformat.read(path, as_version=4)
    os.environ.setdefault("MPLBACKEND", "Agg")
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()  # raises CellExecutionError (with the traceback) on any cell error
    return nb


def _tagged_output(nb, tag: str) -> str:
    for cell in nb.cells:
        if tag in cell.get("metadata", {}).get("tags", []):
            for out in cell.get("outputs", []):
                if out.get("output_type") == "execute_result":
                    return out["data"]["text/plain"]
    raise AssertionError(f"no executed cell tagged {tag!r} with a result")


def test_notebooks_exist():
    assert [p.name for p in NOTEBOOKS][:1] == ["01_quickstart.ipynb"]


@pytest.mark.slow
@pytest.mark.xdist_group(name="notebooks")
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path):
    nb = _execute(path)
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, errors
    if path.name == "01_quickstart.ipynb":
        scores = ast.literal_eval(_tagged_output(nb, "scores"))
        for key in ("grf_err_n_per_kg", "cop_err_cm", "tau_hka_rmse_n_m_per_kg", "root_residual_pct_bw"):
            assert math.isfinite(scores[key]), (key, scores)
        assert scores["friction_violation_frac"] == 0.0
