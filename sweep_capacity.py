"""Estimate how many UAVs an airspace can carry (thin CLI over ``jaxuam.capacity``).

Examples::

    python sweep_capacity.py --n 1..20                      # default: 3 densities, 4 controllers
    python sweep_capacity.py --n 1,5..10 --static 0,18 --dynamic 0,2 --episodes 500
    python sweep_capacity.py --n 10..200:10 --area 20x20 --controllers ddpg,mvp --episodes 20
    python sweep_capacity.py --policy runs/my-run/traffic   # another trained policy

Exit status: 0 on success, 2 on bad input (one line saying why), 130 when interrupted.
"""

from __future__ import annotations

import sys

from jaxuam.capacity_cli import main
from jaxuam.hostdevices import set_cpu_devices

if __name__ == "__main__":
    set_cpu_devices()
    sys.exit(main())
