"""The DDPG trainer: presets, the run's config, the jitted loop, lanes, evaluation, driver, CLI.

``presets`` (learner presets, stage budgets), ``config`` (``TrainConfig``), ``loop``
(``make_train``: the jitted chunk), ``lanes`` (seeds sharded over devices), ``evaluate`` (greedy
evaluation through the rollout engine), ``driver`` (``train``: chunks, checkpoints, the policy),
``cli`` (``train.py``).
"""
