"""The capacity sweep: every cell (N UAVs x density x controller x episode), batched.

``spec`` defines a sweep and checks it, ``batch`` lays its airspaces over controller slices and
devices, ``run`` compiles and flies them (one jitted program per UAV class's reset and per slice,
every N and density of the class batched in it; the rollout engine per slice), ``stats`` turns outcomes
into cell rows and the capacity, ``cli`` is ``sweep_capacity.py``.
"""
