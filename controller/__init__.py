"""Control policies, the Kalman estimator and the controller runtime."""

import plant_emulator  # noqa: F401  (chooses the numba cache folder before numba is imported)
