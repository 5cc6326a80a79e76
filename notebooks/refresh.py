"""Run notebooks top to bottom and store them with their outputs (`make notebooks`).

    .venv/bin/python notebooks/refresh.py                 # every notebook here
    .venv/bin/python notebooks/refresh.py 04_real_photos  # some (names with or without .ipynb)

Each runs in its full configuration (`FMOCAP_NOTEBOOK_QUICK` unset: the test suite sets it for the
notebooks' small runs), in a fresh kernel in a scratch folder (what it writes is thrown away) and is written back in
place with its outputs, the run's timing metadata left out so that a refresh that changes nothing
shows no diff beyond the outputs. A notebook over `MAX_BYTES` with its outputs is refused (one line,
exit 1): draw its pictures smaller. A notebook that fails is left as it was (exit 1, the cell named).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
MAX_BYTES = 1_000_000
"""The most a notebook with its outputs may weigh (the issue: each under 1 MB)."""
TIMEOUT_S = 1200
"""The most one cell may take."""
QUICK_VARIABLE = "FMOCAP_NOTEBOOK_QUICK"
"""Picks a notebook's small configuration (the test suite's); removed here, so the full run is stored."""


def _clean(notebook) -> None:
    """Drop what changes at every run without meaning anything: execution timestamps."""
    for cell in notebook.cells:
        cell.metadata.pop("execution", None)
    notebook.metadata.pop("widgets", None)


def refresh(path: Path) -> tuple[int, float]:
    """Execute `path` and write it back with its outputs; returns (bytes, seconds)."""
    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError

    notebook = nbformat.read(path, as_version=4)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fmocap_notebook_") as scratch:
        client = NotebookClient(notebook, timeout=TIMEOUT_S, kernel_name="python3",
                                resources={"metadata": {"path": scratch}})
        try:
            client.execute()
        except CellExecutionError as err:
            lines = str(err).strip().splitlines()
            where = [line for line in lines if line.lstrip().startswith("---->")]  # the failing line
            first = lines[-1] if lines else "a cell failed"
            at = f" at `{where[-1].split('---->', 1)[1].strip()}`" if where else ""
            raise SystemExit(f"notebooks/refresh.py: {path.name}: {first}{at} (left unchanged)") from None
    _clean(notebook)
    text = nbformat.writes(notebook) + "\n"
    size = len(text.encode())
    if size > MAX_BYTES:
        raise SystemExit(f"notebooks/refresh.py: {path.name} is {size / 1e6:.2f} MB with its outputs, over "
                         f"{MAX_BYTES / 1e6:.0f} MB: draw its pictures smaller (left unchanged)")
    path.write_text(text)
    return size, time.perf_counter() - started


def main(argv: list[str]) -> int:
    os.environ.pop(QUICK_VARIABLE, None)  # the kernels inherit the environment: store the full runs
    names = [a if a.endswith(".ipynb") else f"{a}.ipynb" for a in argv]
    paths = [HERE / n for n in names] if names else sorted(HERE.glob("*.ipynb"))
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        print(f"notebooks/refresh.py: no such notebook: {', '.join(missing)}", file=sys.stderr)
        return 2
    for path in paths:
        try:
            size, seconds = refresh(path)
        except SystemExit as err:
            print(err, file=sys.stderr)
            return 1
        print(f"{path.name}: {seconds:.0f} s, {size / 1e3:.0f} kB with outputs", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
