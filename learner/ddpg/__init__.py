"""The DDPG baseline: the Gymnasium env `VAWT-v0` and training on stable-baselines3."""
