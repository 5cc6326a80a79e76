"""Collect finished hand experiments into the paper's tables 2, 3 and 4 (markdown).

    python experiments/hand_tables.py                 # every table, from runs/<preset>/
    python experiments/hand_tables.py --table table4 --runs runs --out tables.md

A row reads `runs/<preset>/eval_final.json` (`eval_hand.py`) or, failing that, the final evaluation
in `results.json` (`train_hand.py`). Rows not run yet show "-". Table 2's columns are STB and RHD (3D
AUC 20-50 mm; `--auc-3d` picks hand3d's slice of its 0-50 mm curve, the default, or
linspace(20, 50, 15)) and MPII+NZSL (2D AUC 0-30 px); tables 3 and 4 report MPII+NZSL, with the
datasets or augmentations of each row ticked as in the paper.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

_SETS = {"STB": "stb:test", "RHD": "rhd:evaluation", "MPII+NZSL": "mpii_nzsl:manual_test"}
_DATASET_COLUMNS = ("freihand", "ho3d", "mtc", "stb", "rhd")
_AUG_COLUMNS = (("Position", "translate"), ("Rescale", "scale"), ("Color Jittering", "color"),
                ("Rotation", "rotate"), ("Motion Blur", "motion_blur"))


def _results(run: Path) -> dict[str, dict]:
    final = run / "eval_final.json"
    if final.exists():
        return json.loads(final.read_text())["sets"]
    summary = run / "results.json"
    if not summary.exists():
        return {}
    data = json.loads(summary.read_text())
    if not data.get("finished"):
        return {}
    last: dict[str, dict] = {}
    for row in data.get("evals", []):
        last[row["dataset"]] = row
    return last


def _cell(results: dict, spec: str, key: str) -> str:
    value = results.get(spec, {}).get(key)
    return "-" if value in (None, "") else f"{float(value):.3f}"


def table_markdown(table: str, runs: Path, auc_3d: str = "auc_20_50_hand3d_slice") -> str:
    """One table in the paper's layout, from the run folders under `runs`."""
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from fmocap_jax.training.augment import TABLE4_AUGMENTATIONS
    from fmocap_jax.training.experiments import HAND_PRESETS, TABLE_ROWS

    lines = []
    if table == "table2":
        lines += ["| Method | STB | RHD | MPII+NZSL |", "|---|---|---|---|"]
        for label, preset in TABLE_ROWS[table]:
            r = _results(runs / preset)
            lines.append(f"| {label} | {_cell(r, _SETS['STB'], auc_3d)} | {_cell(r, _SETS['RHD'], auc_3d)} | "
                         f"{_cell(r, _SETS['MPII+NZSL'], 'auc_2d_0_30')} |")
    elif table == "table3":
        lines += ["| FreiHAND | HO-3D | MTC | STB | RHD | MPII+NZSL |", "|---|---|---|---|---|---|"]
        for _, preset in TABLE_ROWS[table]:
            used = {d for d, _ in HAND_PRESETS[preset].datasets}
            ticks = " | ".join("x" if d in used else "" for d in _DATASET_COLUMNS)
            lines.append(f"| {ticks} | {_cell(_results(runs / preset), _SETS['MPII+NZSL'], 'auc_2d_0_30')} |")
    elif table == "table4":
        lines += ["| " + " | ".join(c for c, _ in _AUG_COLUMNS) + " | MPII+NZSL |", "|---|---|---|---|---|---|"]
        for _, preset in TABLE_ROWS[table]:
            aug = TABLE4_AUGMENTATIONS[HAND_PRESETS[preset].augmentation]
            ticks = " | ".join("x" if getattr(aug, a) else "" for _, a in _AUG_COLUMNS)
            lines.append(f"| {ticks} | {_cell(_results(runs / preset), _SETS['MPII+NZSL'], 'auc_2d_0_30')} |")
    else:
        raise ValueError(f"unknown table {table!r}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--table", choices=("table2", "table3", "table4"), action="append")
    p.add_argument("--runs", default="runs", help="the folder holding one run folder per preset")
    p.add_argument("--auc-3d", default="hand3d_slice", choices=("hand3d_slice", "linspace"))
    p.add_argument("--out", help="also write the markdown here")
    args = p.parse_args(argv)
    key = "auc_20_50_hand3d_slice" if args.auc_3d == "hand3d_slice" else "auc_20_50_linspace"
    text = "\n\n".join(f"## {t}\n\n" + table_markdown(t, Path(args.runs), key)
                       for t in (args.table or ["table2", "table3", "table4"]))
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
