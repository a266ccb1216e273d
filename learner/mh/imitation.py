"""The start of training stage S4: the rich RBF fitted to the causal MPC's feedback law
(docs/learning.md, "Capturing the gusts: stage S4").

:func:`mpc_law` tabulates the MPC's first command after a re-plan under persistence as a static
law I_mpc(U_w [m/s], omega_r [rad/s]) [A]; :func:`visit_weights` weights its cells by how often
the MPC's rollouts on the stage's training winds visit them; :func:`fit_law` fits the rich RBF's
U_w and omega_r widths and weights to it (scipy least squares) and :func:`imitation_theta`
returns that theta (the other inputs' weights 0); :func:`law_figure` plots both. Why the rich RBF
and not the paper's: docs/learning.md "Decisions", "Stage S4's start"."""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.optimize import least_squares

from controller.kernels import rbf_output
from controller.planning.mpc import MpcSettings, mpc_policy
from controller.planning.mpc_kernel import MPC_DOMEGA, MPC_JTRIP, plan
from controller.policies import RBF_BIAS_A, rbf_centers, rbf_policy
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams

LAW_U_M_S = np.arange(2.0, 20.0 + 1e-9, 0.25)  # the wind grid of the tabulated law [m/s]
ACTIVE = (0, 4)  # the inputs the fit uses: U_w and omega_r
VISIT_SMOOTH = (4.0, 8.0)  # Gaussian smoothing of the visit counts [grid cells: U_w, omega]
VISIT_FLOOR = 0.01  # weight of cells the MPC never visits, relative to the most visited
# ridge on the 12 weights [1/A, against residuals in A]: without it the wide, nearly collinear
# Gaussians fit the law with weights of thousands that cancel; 0.01 keeps them at tens for the
# same energy (docs/learning.md)
RIDGE = 0.01
FIT_SEED = 1  # sensor-noise seed of the MPC rollouts that give the visit weights


def mpc_law(settings: MpcSettings | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(U_w grid [m/s], omega grid [rad/s], I_mpc [A] of shape (U, omega)): the first feedback
    row of the MPC's plan with the wind held at each U_w (dU_w/dt = 0)."""
    pol = mpc_policy(settings or MpcSettings())
    n_omega = int(pol.prm[MPC_JTRIP]) + 1
    table = np.empty((LAW_U_M_S.size, n_omega))
    for k, u in enumerate(LAW_U_M_S):
        st = pol.initial_state()
        plan(pol.prm, st, float(u), 0.0)
        table[k] = st[:n_omega]
    return LAW_U_M_S.copy(), np.arange(n_omega) * pol.prm[MPC_DOMEGA], table


def visit_weights(winds: list[str], duration_s: float, u_grid: np.ndarray,
                  omega_grid: np.ndarray, plant: PlantParams, mpc: str = "mpc") -> np.ndarray:
    """Weights of the law's cells: the MPC's visits on ``winds`` (true U_w, measured omega_r,
    one count per control period), smoothed by VISIT_SMOOTH, scaled to 1 at the most visited,
    with VISIT_FLOOR everywhere."""
    counts = np.zeros((u_grid.size, omega_grid.size))
    du, dw = u_grid[1] - u_grid[0], omega_grid[1] - omega_grid[0]
    for w in winds:
        rec = Scenario(w, duration_s, plant, seed=FIT_SEED).run(mpc, record=True)
        iu = np.clip(np.round((rec.column("u_w_m_s") - u_grid[0]) / du), 0, u_grid.size - 1)
        iw = np.clip(np.round(rec.column("z_omega_rad_s") / dw), 0, omega_grid.size - 1)
        np.add.at(counts, (iu.astype(int), iw.astype(int)), 1.0)
    smooth = gaussian_filter(counts, VISIT_SMOOTH)
    return smooth / smooth.max() + VISIT_FLOOR


def rich_theta(free: np.ndarray, base: np.ndarray) -> np.ndarray:
    """The 42-value rich theta of the 14 free values [sigma_U, sigma_omega, w_i,U (6),
    w_i,omega (6)]: the other widths from ``base``, the other weights 0."""
    theta = np.zeros(42)
    theta[:6] = base[:6]
    theta[ACTIVE[0]], theta[ACTIVE[1]] = free[0], free[1]
    for i in range(6):
        theta[6 + 6 * i + ACTIVE[0]] = free[2 + i]
        theta[6 + 6 * i + ACTIVE[1]] = free[8 + i]
    return theta


def _basis(x: np.ndarray, centres: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-((x[:, None] - centres[None, :]) ** 2) / (2.0 * sigma * sigma))


def fit_law(u_grid: np.ndarray, omega_grid: np.ndarray, table: np.ndarray, weights: np.ndarray,
            i_max_a: float, base: np.ndarray) -> tuple[np.ndarray, dict]:
    """(rich theta, fit summary): weighted least squares of clip(F) on the law."""
    centres = rbf_centers()
    uu, ww = np.meshgrid(u_grid, omega_grid, indexing="ij")
    u, w, target = uu.ravel(), ww.ravel(), table.ravel()
    sw = np.sqrt(weights.ravel())

    def output(p: np.ndarray) -> np.ndarray:
        f = (RBF_BIAS_A + _basis(u, centres[:, ACTIVE[0]], p[0]) @ p[2:8]
             + _basis(w, centres[:, ACTIVE[1]], p[1]) @ p[8:14])
        return np.clip(f, 0.0, i_max_a)

    # start: widths of one centre spacing, a current rising with omega and falling with U_w
    spacing = centres[1] - centres[0]
    p0 = np.concatenate(([spacing[ACTIVE[0]], spacing[ACTIVE[1]]], np.zeros(6),
                         np.linspace(-5.0, 10.0, 6)))
    t0 = time.perf_counter()
    sol = least_squares(lambda p: np.concatenate(((output(p) - target) * sw, RIDGE * p[2:])), p0,
                        bounds=(np.r_[[0.1, 0.1], [-1e5] * 12], np.r_[[50.0, 50.0], [1e5] * 12]),
                        x_scale=np.r_[[1.0, 5.0], [5.0] * 12], max_nfev=4000)
    resid = output(sol.x) - target
    visited = weights.ravel() > 0.1
    theta = rich_theta(sol.x, base)
    return theta, {
        "method": "scipy.optimize.least_squares on clip(F, 0, I_max) - I_mpc, weighted by the "
                  f"MPC's visits, ridge {RIDGE:g} on the weights",
        "free_values": ["sigma_U", "sigma_omega"] + [f"w_{i + 1},U" for i in range(6)]
                       + [f"w_{i + 1},omega" for i in range(6)],
        "free": [float(x) for x in sol.x], "nfev": int(sol.nfev), "status": int(sol.status),
        "rms_a_weighted": float(np.sqrt(np.sum(resid**2 * weights.ravel())
                                        / np.sum(weights.ravel()))),
        "rms_a_visited": float(np.sqrt(np.mean(resid[visited] ** 2))),
        "wall_s": time.perf_counter() - t0,
    }


def imitation_theta(winds: list[str], duration_s: float, base: np.ndarray,
                    plant: PlantParams | None = None, settings: MpcSettings | None = None
                    ) -> tuple[np.ndarray, dict, tuple]:
    """(rich theta, provenance, (U grid, omega grid, law, weights)): the MPC's law, weighted by
    its visits on the training winds, fitted by the rich RBF."""
    plant = plant or PlantParams.from_knobs(noise=True)
    settings = settings or MpcSettings()
    u_grid, omega_grid, table = mpc_law(settings)
    weights = visit_weights(winds, duration_s, u_grid, omega_grid, plant, settings.spec)
    theta, fit = fit_law(u_grid, omega_grid, table, weights, plant.i_max_a, base)
    doc = {"imitates": settings.spec, "law": "first feedback row of the MPC's plan with the "
           "wind held at U_w, U_w 2 .. 20 m/s step 0.25, the MPC's omega grid",
           "visit_winds": winds, "visit_duration_s": duration_s, "visit_noise_seed": FIT_SEED,
           **fit}
    return theta, doc, (u_grid, omega_grid, table, weights)


def law_figure(theta: np.ndarray, law: tuple, path: Path | None = None,
               u_show: tuple[float, ...] = (4.0, 6.0, 8.0, 10.0, 12.0)) -> bytes:
    """PNG: the MPC's law and the fitted rich RBF, I_L_ref against omega_r at a few U_w, with
    the visit weights shaded; written to ``path`` when given. Returns the PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    u_grid, omega_grid, table, weights = law
    pol = rbf_policy(theta, name="rbf-rich")
    fig, ax = plt.subplots(figsize=(9, 4.8))
    x = np.zeros(6)
    for n, u in enumerate(u_show):
        k = int(np.argmin(np.abs(u_grid - u)))
        colour = f"C{n}"
        x[ACTIVE[0]] = u_grid[k]
        fit = []
        for om in omega_grid:
            x[ACTIVE[1]] = om
            fit.append(min(max(rbf_output(pol.prm, x, True), 0.0), pol.prm[0]))
        ax.plot(omega_grid, table[k], ".", ms=3, color=colour, label=f"mpc, U_w {u_grid[k]:g} m/s")
        ax.plot(omega_grid, fit, "-", lw=1.2, color=colour,
                label="rich RBF fit (lines)" if n == 0 else None)
        seen = weights[k] > 0.1
        if seen.any():
            ax.axvspan(omega_grid[seen][0], omega_grid[seen][-1], ymin=0.0, ymax=0.03 + 0.02 * n,
                       color=colour, alpha=0.3, lw=0)
    ax.set_xlabel("omega_r [rad/s]")
    ax.set_ylabel("I_L_ref [A]")
    ax.set_title("the MPC's feedback law under persistence and its rich-RBF fit "
                 "(bars: omega range the MPC visits)", fontsize=9)
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    data = buf.getvalue()
    if path is not None:
        Path(path).write_bytes(data)
    return data
