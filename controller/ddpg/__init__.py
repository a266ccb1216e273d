"""The DDPG actor as plain arrays: actor files and the numba MLP (no torch)."""
