"""Fine-tune the body module (paper section 4.1): SPIN's losses with our SMPL-X, EFT pseudo ground truth.

    python experiments/train_body.py --preset body-smoke --json     # synthetic bodies, a few CPU minutes
    python experiments/train_body.py --preset body-eft --data-root /data --out runs/body-eft

`body-eft` reads, under the data root, `eft_fitting/COCO2014-All-ver01.json` (EFT's fits), `coco/train2014/`
and the starting network `smplx_spin/body_module.pt` (FrankMocap's body checkpoint); the run folder gets
the same files as a hand run (`train_hand.py`) and `body_regressor.npz` (`fmocap run --body-checkpoint`).
With `--json` the last line of stdout is one JSON object: steps, loss_first, loss_last, mpjpe_first,
mpjpe_last (held-out synthetic bodies, mm). `--devices N` and multi-host as in `train_hand.py`.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _train_cli  # noqa: E402  (no JAX import before --devices is read)


def main(argv=None) -> int:
    return _train_cli.main(sys.argv[1:] if argv is None else argv, kind="body",
                           description=__doc__.splitlines()[0], default_preset="body-smoke")


if __name__ == "__main__":
    sys.exit(main())
