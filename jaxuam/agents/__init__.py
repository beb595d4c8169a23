"""DDPG pieces: networks, the device-resident replay buffer and the update step."""
