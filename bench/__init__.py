"""VAWT HIL bench: command line, orchestration, recorder and reports."""

__version__ = "0.1.0"
