"""Train a DDPG pilot for a jaxuam stage (thin CLI over ``jaxuam.training.cli``).

Examples::

    python train.py --stage free                         # default preset (route reward, taught)
    python train.py --stage free --compare-rewards       # both rewards in one call (paper Fig. 3)
    python train.py --stage ppz --out runs/ppz
    python train.py --stage dense --init-from runs/ppz   # transfer learning (paper, Training)
    python train.py --curriculum ppz,dense --out runs/cur
    python train.py --resume runs/ppz                    # continue a stopped run
    python train.py --evaluate runs/cur/dense --stage crossing --out runs/eval-crossing

Exit status: 0 on success, 2 on bad input (with one line saying why), 3 if training diverged,
130 when interrupted. The same command is installed as ``jaxuam-train``.
"""

from __future__ import annotations

import sys

from jaxuam.training.cli import main

if __name__ == "__main__":
    sys.exit(main())
