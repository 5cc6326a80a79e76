"""Train the hand module: one named preset per experiment of the paper (tables 2-4) and `smoke`.

    python experiments/train_hand.py --preset smoke --json          # synthetic hands, a few CPU minutes
    python experiments/train_hand.py --preset table2-full --data-root /data/hands --out runs/table2-full
    python experiments/train_hand.py --preset smoke --devices 2     # data parallel (CPU: devices faked)
    python experiments/train_hand.py --list                         # the presets

Each run folder holds config.json, checkpoint.npz (resumed when the same command runs again),
train_log.jsonl, eval.csv, results.json and hand_regressor.npz (`fmocap run --hand-checkpoint`).
`experiments/hand_tables.py` collects finished runs into the paper's tables. With `--json` the last
line of stdout is one JSON object: steps, loss_first, loss_last, auc_first, auc_last (the held-out
3D AUC 20-50 mm of the first evaluation dataset) and the run's folder.

Datasets (`--data-root R`, or $FMOCAP_DATA): R/FreiHAND, R/HO3D, R/STB, R/RHD_published_v2,
R/MTC, R/hand_labels (MPII+NZSL), each in its official layout (`fmocap_jax.training.datasets`).

Multi-host: `--coordinator host:port --num-processes P --process-id i` on every host calls
`jax.distributed.initialize`; `--devices` then counts all hosts' devices.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _train_cli  # noqa: E402  (no JAX import before --devices is read)


def main(argv=None) -> int:
    return _train_cli.main(sys.argv[1:] if argv is None else argv, kind="hand",
                           description=__doc__.splitlines()[0], default_preset="smoke")


if __name__ == "__main__":
    sys.exit(main())
