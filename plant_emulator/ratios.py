"""Ratios of two energies [J] that stay strict JSON: a figure against a reference of 0 J is None
(JSON null) with no ZeroDivisionError, NaN or Infinity. Used by the bus-vs-offline figures of
bench (run, soak, main, fleet) and by the sweep's E_elec / kw2 (learner/campaigns/)."""

from __future__ import annotations


def rel_diff(value: float, reference: float) -> float | None:
    """value / reference - 1, the bus-vs-offline figure; 0.0 when both are equal (0 J against
    0 J: a run too short to produce energy) and None (JSON null) when only the reference is 0."""
    if value == reference:
        return 0.0
    return value / reference - 1.0 if reference != 0 else None


def ratio(value: float, reference: float) -> float | None:
    """value / reference: 1.0 when both are equal (0 J against 0 J too), None when only the
    reference is 0; the plain quotient otherwise, to the last bit (not :func:`rel_diff` + 1)."""
    if value == reference:
        return 1.0
    return value / reference if reference != 0 else None
