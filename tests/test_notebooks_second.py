"""The other half of the notebooks, run top to bottom (see `test_notebooks.SECOND_FILE`)."""

import pytest

from test_notebooks import NOTEBOOKS, SECOND_FILE, run_notebook


@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if p.name in SECOND_FILE], ids=lambda p: p.name)
@pytest.mark.timeout(1800)  # a whole notebook (05 took 13 min in a fresh clone under double load, its quick run 21 min at a load of 10); a cell: CELL_TIMEOUT_S
def test_notebook_runs(path, tmp_path, monkeypatch):
    run_notebook(path, tmp_path, monkeypatch)
