"""The capacity sweep: every cell (N UAVs x density x controller x episode) in one jitted call.

``spec`` defines a sweep and checks it, ``batch`` lays its airspaces over controller slices and
devices, ``run`` is the one jitted call (the rollout engine per slice), ``stats`` turns outcomes
into cell rows and the capacity, ``cli`` is ``sweep_capacity.py``.
"""
