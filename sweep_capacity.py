"""Estimate how many UAVs an airspace can carry (thin CLI over ``jaxuam.sweep.cli``).

Examples::

    python sweep_capacity.py --n 1..20                      # default: 3 densities, 4 controllers
    python sweep_capacity.py --n 1,5..10 --static 0,18 --dynamic 0,2 --episodes 500
    python sweep_capacity.py --n 10..200:10 --area 20x20 --controllers ddpg,mvp --episodes 20
    python sweep_capacity.py --policy runs/my-run/traffic   # another trained policy

Exit status: 0 on success, 2 on bad input (one line saying why), 130 when interrupted.
The same command is installed as ``jaxuam-sweep``.
"""

from __future__ import annotations

import sys

from jaxuam.sweep.cli import main

if __name__ == "__main__":
    sys.exit(main())
