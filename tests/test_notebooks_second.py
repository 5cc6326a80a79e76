"""The other half of the notebooks, run top to bottom (see `test_notebooks.SECOND_FILE`)."""

import pytest

from test_notebooks import NOTEBOOKS, SECOND_FILE, run_notebook


@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if p.name in SECOND_FILE], ids=lambda p: p.name)
def test_notebook_runs(path, tmp_path):
    run_notebook(path, tmp_path)
