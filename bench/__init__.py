"""VAWT HIL bench: command line, orchestration, recorder and reports."""

import plant_emulator  # noqa: F401  (chooses the numba cache folder before numba is imported)

__version__ = "0.1.0"
