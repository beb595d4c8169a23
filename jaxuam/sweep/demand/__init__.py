"""The sustained-demand sweep: flights per hour an airspace carries, and the delay it costs.

``spec`` (what it runs and its sizes), ``run`` (the batched jitted programs), ``stats`` (per-cell
rows and the capacity with its interval), ``cli`` (``sweep_capacity.py --demand``).
"""
