"""RL-MCMC: pseudo-marginal Metropolis-Hastings over the RBF policy parameters."""

import plant_emulator  # noqa: F401  (chooses the numba cache folder before numba is imported)
