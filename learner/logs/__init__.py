"""Recorder logs read for learning: training windows, the signals of a fit, bulk columns."""
