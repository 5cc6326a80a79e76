"""Every notebook under notebooks/ runs top to bottom (a notebook that no longer runs fails the build),
some notebooks' printed results are checked (`CHECKS`; the newer ones end with their own asserts),
and every notebook is stored with its outputs (`make notebooks`), pictures included, under 1 MB.

The suite runs them in their small configuration (`QUICK_VARIABLE` set: a notebook's parameters cell
shrinks frames, steps and seeds; every cell still runs), the stored outputs are the full run's."""

import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
QUICK_VARIABLE = "FMOCAP_NOTEBOOK_QUICK"
"""Set to 1 in a notebook's kernel: its parameters cell picks the small configuration."""
CELL_TIMEOUT_S = 1200
"""The most one cell may take (05's compiling cell took 11.5 min in its quick run at a load of 10 on 2 cores)."""


def _table_rows(text: str, columns: int) -> dict[str, list[float]]:
    """`{label: numbers}` of the printed table lines `label  n1  n2 ...` with `columns` numbers (a
    label's words are one space apart)."""
    number = r"\s+(-?[\d.]+|nan)"
    pattern = re.compile(rf"^(\S+(?: \S+)*){number * columns}\s*$", re.MULTILINE)
    return {m.group(1).strip(): [float(v) for v in m.groups()[1:]] for m in pattern.finditer(text)}


def _check_pipeline(notebook, stdout: str) -> None:
    """03_pipeline: the run's accuracy is in bounds and rotation-aware smoothing helps."""
    images = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.get("outputs", [])
              if o.output_type == "display_data" and "image/png" in o.get("data", {})]
    assert len(images) >= 2, "the overlay and the parameter plot"
    run = _table_rows(stdout, 4)  # run, body mm, hand mm, 2D px, reproj px
    assert run["smooth=False"][0] < 100 and run["smooth=False"][1] < 30, run
    assert run["smooth=False"][2] < 3 and run["smooth=False"][3] < 5, run
    rows = _table_rows(stdout, 3)  # run, body mm, hand mm, 2D px
    raw, on_so3 = rows["smooth=False"], rows["here, on SO(3)"]
    assert on_so3[0] < raw[0] and on_so3[1] < raw[1], rows
    # the pipeline smooths rotations on SO(3), as the notebook does itself (the same 3D errors), and
    # the cameras in image coordinates (the notebook smooths the per-crop cameras: a larger 2D error)
    assert all(abs(a - b) <= 0.05 for a, b in zip(rows["smooth=True"][:2], on_so3[:2])), rows
    assert rows["smooth=True"][2] < on_so3[2], rows
    assert rows["here, per component"][0] > 2 * raw[0], rows  # the per-component filter fails at angle pi


CHECKS = {"03_pipeline.ipynb": _check_pipeline}


def test_there_are_notebooks():
    assert NOTEBOOKS


def _pictures(notebook) -> int:
    return sum(1 for cell in notebook.cells if cell.cell_type == "code" for o in cell.get("outputs", [])
               if o.output_type in ("display_data", "execute_result")
               and {"image/png", "image/jpeg"} & set(o.get("data", {})))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_stored_with_its_outputs(path):
    """A reader on the repository's page sees results: every code cell was run (in order, by one
    kernel: `make notebooks`), there are pictures, and the file stays under 1 MB."""
    notebook = nbformat.read(path, as_version=4)
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    counts = [cell.get("execution_count") for cell in code]
    unrun = [i for i, n in enumerate(counts) if n is None]
    assert not unrun, f"{path.name}: code cells {unrun} were not run: `make notebooks`, then commit"
    assert counts == sorted(counts), f"{path.name}: cells run out of order ({counts}): `make notebooks`"
    assert not [o for cell in code for o in cell.outputs if o.output_type == "error"], f"{path.name}: an error is stored"
    assert _pictures(notebook) >= 2, f"{path.name}: fewer than 2 pictures among its outputs"
    assert path.stat().st_size < 1_000_000, f"{path.name}: {path.stat().st_size} bytes"


SECOND_FILE = ("02_integration.ipynb", "04_real_photos.ipynb", "06_ablation.ipynb")
"""The notebooks run by `test_notebooks_second.py`: `make test` hands whole files to its 2 processes
(`--dist loadfile`), so the ~20 minutes of notebooks are split over two files of about equal time."""


def run_notebook(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Execute a copy of the notebook in a fresh kernel (cwd `tmp_path`, `QUICK_VARIABLE` set: the
    small configuration); no cell may fail, and its `CHECKS` entry (if any) must hold."""
    monkeypatch.setenv(QUICK_VARIABLE, "1")  # the kernel inherits this process's environment
    notebook = nbformat.read(path, as_version=4)
    NotebookClient(notebook, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    errors = [o for o in outputs if o.output_type == "error"]
    assert not errors
    if path.name in CHECKS:
        stdout = "".join(o.text for o in outputs if o.output_type == "stream" and o.name == "stdout")
        CHECKS[path.name](notebook, stdout)


@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if p.name not in SECOND_FILE], ids=lambda p: p.name)
@pytest.mark.timeout(1800)  # a whole notebook (05 took 13 min in a fresh clone under double load, its quick run 21 min at a load of 10); a cell: CELL_TIMEOUT_S
def test_notebook_runs(path, tmp_path, monkeypatch):
    run_notebook(path, tmp_path, monkeypatch)
