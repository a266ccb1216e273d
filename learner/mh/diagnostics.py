"""Per-run diagnostics: acceptance, R-hat and ESS per parameter (ArviZ), trace plots (PNG)."""

from __future__ import annotations

import logging
import math
import warnings
from contextlib import contextmanager

import numpy as np

from learner.mh.mh import Chain


def param_names(d: int) -> list[str]:
    if d == 12:
        return [f"sigma_{j + 1}" for j in range(6)] + [f"w_{i + 1}" for i in range(6)]
    if d == 42:
        return ([f"sigma_{j + 1}" for j in range(6)]
                + [f"w_{i + 1}{j + 1}" for i in range(6) for j in range(6)])
    return [f"theta_{k}" for k in range(d)]


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


@contextmanager
def _quiet_arviz():
    """ArviZ (yielded), with its own noise kept off the terminal: its once-a-day FutureWarning on
    import (the coming refactor), its "Shape validation failed" log line for a single chain (R-hat
    is then computed on the split chain, as chain_diagnostics says), and the RuntimeWarnings of
    R-hat on a chain that never moved (NaN, reported as null)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", RuntimeWarning)
        import arviz as az

        # ArviZ's logger is its own Logger instance (arviz._log), not logging.getLogger("arviz")
        logger = getattr(az, "_log", None) or logging.getLogger("arviz")
        level = logger.level
        logger.setLevel(logging.ERROR)
        try:
            with np.errstate(all="ignore"):
                yield az
        finally:
            logger.setLevel(level)


def chain_diagnostics(chains: list[Chain], burn_frac: float = 0.5) -> dict:
    """Acceptance per chain; R-hat (rank-normalised) and bulk ESS per parameter on the second half.

    With one chain R-hat is computed by ArviZ on the split chain.
    """
    with _quiet_arviz() as az:
        return _chain_diagnostics(az, chains, burn_frac)


def _chain_diagnostics(az, chains: list[Chain], burn_frac: float) -> dict:
    samples = np.stack([c.samples[1:] for c in chains])          # (chains, draws, d)
    n = samples.shape[1]
    kept = samples[:, int(n * burn_frac):, :]
    d = kept.shape[2]
    names = param_names(d)
    out = {
        "chains": len(chains),
        "iterations": int(n),
        "burn_in": int(n * burn_frac),
        "acceptance": [c.acceptance for c in chains],
        "acceptance_mean": float(np.mean([c.acceptance for c in chains])),
        "prior_rejections": [c.prior_rejections for c in chains],
        "rollouts": [c.n_rollouts for c in chains],
        "log_J_final": [float(c.log_j[-1]) for c in chains],
        "log_J_max": [float(np.max(c.log_j)) for c in chains],
        "wall_s": [c.meta.get("wall_s") for c in chains],
    }
    if kept.shape[1] >= 4:
        ds = az.convert_to_dataset({"theta": kept}, coords={"p": names}, dims={"theta": ["p"]})
        rhat = az.rhat(ds)["theta"].values
        ess = az.ess(ds, method="bulk")["theta"].values
        out["rhat"] = {nm: _finite(v) for nm, v in zip(names, rhat)}
        out["ess_bulk"] = {nm: _finite(v) for nm, v in zip(names, ess)}
        out["rhat_max"] = _finite(np.nanmax(rhat)) if np.any(np.isfinite(rhat)) else None
        out["ess_min"] = _finite(np.nanmin(ess)) if np.any(np.isfinite(ess)) else None
    return out


def trace_plot(chains: list[Chain], path, title: str = "") -> None:
    """One panel per parameter (up to 12 for the paper policy; sigmas + first weights otherwise)
    plus the kept log J-hat, every chain overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = chains[0].samples.shape[1]
    names = param_names(d)
    show = list(range(min(d, 12))) if d <= 12 else list(range(6)) + list(range(6, 42, 6))
    panels = len(show) + 1
    cols = 4
    rows = -(-panels // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.0 * rows), sharex=True)
    axes = np.atleast_1d(axes).ravel()
    for a, k in zip(axes, show):
        for c in chains:
            a.plot(c.samples[:, k], lw=0.7)
        a.set_title(names[k], fontsize=8)
        a.tick_params(labelsize=7)
    a = axes[len(show)]
    for c in chains:
        lj = np.asarray(c.log_j, dtype=float)
        a.plot(lj, lw=0.7)
    finite = np.concatenate([c.log_j[np.isfinite(c.log_j)] for c in chains])
    if finite.size:
        lo, hi = np.percentile(finite, [10, 100])
        a.set_ylim(lo - 0.05 * (hi - lo + 1e-9), hi + 0.05 * (hi - lo + 1e-9))
    a.set_title("log J-hat (kept)", fontsize=8)
    a.tick_params(labelsize=7)
    for a in axes[panels:]:
        a.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
