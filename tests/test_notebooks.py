"""The notebooks under notebooks/ run top to bottom without a cell error (nbclient).

Each notebook is executed in a fresh kernel of this interpreter, from the notebooks folder, with
the Agg backend; a cell that raises fails the test with the cell's traceback. The quickstart's
and 06's ``scores`` cells (tagged) are read back and checked: the solve produced finite scores;
04's solves have finite scores and OpenSim's ID tool on their export reproduces the joint torques
within 1 %; 05's every method scored, ddid's forces better than Ko & Badler's;
02's edits are physically valid under their own physics and 03's filter stops the feet sliding
with a small root residual.
A notebook of the development data (``NEEDS_SHARED_DATA``) is skipped when ../shared/data, next
to the repository, is absent.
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
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
NEEDS_SHARED_DATA = {"04_bring_your_own_opensim_data.ipynb", "06_your_own_kinematics.ipynb"}  # they read ../../shared/data from notebooks/


def _param(path: Path):
    marks = []
    if path.name in NEEDS_SHARED_DATA:
        marks += [
            pytest.mark.shared,
            pytest.mark.skipif(
                not SHARED_DATA.is_dir(), reason=f"{path.name} needs the development data in {SHARED_DATA} (absent)"
            ),
        ]
    return pytest.param(path, id=path.stem, marks=marks)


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
@pytest.mark.parametrize("path", [_param(p) for p in NOTEBOOKS])
def test_notebook_executes(path):
    nb = _execute(path)
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, errors
    if path.name == "01_quickstart.ipynb":
        scores = ast.literal_eval(_tagged_output(nb, "scores"))
        for key in ("grf_err_n_per_kg", "cop_err_cm", "tau_hka_rmse_n_m_per_kg", "root_residual_pct_bw"):
            assert math.isfinite(scores[key]), (key, scores)
        assert scores["friction_violation_frac"] == 0.0
    if path.name == "04_bring_your_own_opensim_data.ipynb":
        scores = ast.literal_eval(_tagged_output(nb, "scores"))
        assert len(scores) == 2 and all(math.isfinite(v) for s in scores.values() for v in s.values()), scores
        agreement = ast.literal_eval(_tagged_output(nb, "agreement"))
        if agreement:  # OpenSim installed: its ID tool on the export reproduces the joint torques within 1 %
            assert max(agreement.values()) <= 1.0, agreement
    if path.name == "05_gallery.ipynb":
        scores = ast.literal_eval(_tagged_output(nb, "scores"))
        assert set(scores) == {"ddid", "physics-only", "prior-only", "global-pca", "ko-badler", "spacetime"}
        # the paper's method beats the fixed split of single-frame inverse dynamics on the forces
        assert scores["ddid"]["grf_err_n_per_kg"] < scores["ko-badler"]["grf_err_n_per_kg"], scores
    if path.name == "02_motion_editing.ipynb":
        # every edit physically valid under its own physics (host inverse dynamics, outside the editor)
        scores = ast.literal_eval(_tagged_output(nb, "scores"))
        assert set(scores) == {"heavy shoe", "moon", "ice (mu 0.1)"}
        for name, v in scores.items():
            assert v["root_residual_force_pct_bw_mean"] <= 1.0 and v["root_residual_force_pct_bw_max"] <= 3.0, (name, v)
            assert v["cone_violation_frac"] == 0.0 and v["peak_friction_ratio"] <= v["mu"] + 1e-6, (name, v)
            assert abs(v["balance_error_pct"]) <= 2.0, (name, v)
    if path.name == "03_foot_skate_filtering.ipynb":
        scores = ast.literal_eval(_tagged_output(nb, "scores"))
        noisy, ours = scores["noisy input"], scores["ddid filter"]
        assert ours["slip_mm_per_frame"] < 0.5 * noisy["slip_mm_per_frame"], scores
        assert ours["root_residual_force_pct_bw_mean"] <= 1.0, scores
        assert scores["foot lock"]["slip_mm_per_frame"] < noisy["slip_mm_per_frame"], scores
    if path.name == "06_your_own_kinematics.ipynb":
        scores = ast.literal_eval(_tagged_output(nb, "scores"))
        for key in ("grf_err_n_per_kg", "cop_err_cm", "tau_hka_rmse_n_m_per_kg", "root_residual_pct_bw"):
            assert math.isfinite(scores[key]), (key, scores)
