"""The learner presets: hyper-parameters and observation layout by name (``train.py --preset``).

Each stage's default training budget is its ``Stage.train_steps`` (``jaxuam.airspace.stages``).
"""

from __future__ import annotations

from jaxuam.agents.ddpg import DDPGConfig

PRESETS = {
    # Table 1 of the paper, as printed (tau = 1: the target networks are copies of the online ones).
    "paper": DDPGConfig(
        hidden=(300, 400), gamma=0.9, tau=1.0, lr_actor=5e-5, lr_critic=5e-4, batch_size=256,
        buffer_size=10_000_000, exploration="epsilon", eps_start=1.0, eps_end=0.05,
        eps_decay_steps=200_000, updates_per_step=1,
    ),
    # Ours: TD3's three fixes, 3-step returns and a LayerNorm critic on the radar layout, and the
    # planner's labels cloned while the cloning weight shrinks over the first
    # ``teacher_decay_steps`` (docs/training.md, "The learned pilot" and the ablation: each switch's
    # measured effect at equal wall-clock; the shipped pilot's recipe).
    "default": DDPGConfig(
        hidden=(128, 128), gamma=0.97, tau=0.01, lr_actor=1e-3, lr_critic=1e-3, batch_size=256,
        buffer_size=500_000, exploration="gaussian", noise_std=0.2, max_grad_norm=10.0,
        updates_per_step=2, encoder_features=32, critic_layernorm=True, twin_critics=True,
        target_noise=0.2, target_noise_clip=0.5, policy_delay=2, n_step=3, bc_weight=0.5,
    ),
}
"""Learner hyper-parameters by name (``train.py --preset``)."""

PRESET_LAYOUTS = {"paper": "paper", "default": "radar"}
"""The observation layout each preset trains with unless ``--obs-layout`` says otherwise."""

PRESET_REWARDS = {"paper": "dot", "default": "route"}
"""The reward each preset trains with unless ``--reward`` says otherwise: the paper's Eq. 7, and
ours, progress along the planner's route with a time cost (``docs/training.md``, "The planner as a
teacher")."""
