"""The figures of the reproduction report (`bench reproduce`): the step-10 onset, the paper's
Dryden wind, and the ten-seed energy errors, as PNGs (matplotlib, Agg)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from plant_emulator.params import LAMBDA_STAR, PlantParams, p_star_w  # noqa: E402


def plot_onset(path, names, res):
    p = PlantParams()
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    first = True
    for n, m in zip(names, res):
        tr = m.get("trace")
        if tr is None:
            continue
        t = tr["t_s"]
        label = "rlmcmc(theta_S2)" if n == "S2" else n
        if first:
            ax[0].plot(t, p_star_w(tr["u_w_m_s"]), "k--", lw=1, label="nominal P* (C_p*)")
            ax[1].plot(t, LAMBDA_STAR * tr["u_w_m_s"] / p.r_r_m, "k--", lw=1, label="omega*")
            first = False
        ax[0].plot(t, tr["p_aero_w"], lw=1, label=label)
        ax[1].plot(t, tr["omega_rad_s"], lw=1, label=label)
        ax[2].plot(t, tr["i_l_a"], lw=1, label=label)
        ax[3].plot(t, tr["v_l_v"], lw=1, label=label)
    for a, yl in zip(ax, ("P_aero [W]", "omega_r [rad/s]", "I_L [A]", "V_L [V]")):
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7, ncol=3)
    ax[1].legend(fontsize=7, ncol=3)
    ax[-1].set_xlabel("t [s]")
    fig.suptitle("Step 10 m/s onset")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_dryden(path, traces):
    if not traces:
        return
    fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    any_tr = next(iter(traces.values()))
    t = any_tr["t_s"]
    ax[0].plot(t, any_tr["u_w_m_s"], "k", lw=0.7)
    ax[0].set_ylabel("U_w [m/s]")
    ax[1].plot(t, p_star_w(any_tr["u_w_m_s"]), "k--", lw=0.7, label="P*")
    for n, tr in traces.items():
        ax[1].plot(t, tr["p_aero_w"], lw=0.7, label=n)
        ax[2].plot(t, tr["p_elec_w"], lw=0.7, label=n)
    ax[1].set_ylabel("P_aero [W]")
    ax[2].set_ylabel("P_elec [W]")
    ax[1].legend(fontsize=7, ncol=5)
    ax[2].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle("Dryden realistic wind (seed 1)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_ten(path, ten, seeds):
    fig, ax = plt.subplots(figsize=(9, 4))
    names = [c for c in ("rlmcmc", "mppt1", "mppt2", "kw2", "oracle", "ddpg") if c in ten]
    w = 0.8 / max(1, len(names))
    for i, c in enumerate(names):
        xs = [k + i * w for k, s in enumerate(seeds) if str(s) in ten[c]["per_seed"]]
        ys = [ten[c]["per_seed"][str(s)] for s in seeds if str(s) in ten[c]["per_seed"]]
        ax.bar(xs, ys, w, label=c)
    ax.set_xticks([k + 0.4 - w / 2 for k in range(len(seeds))], [str(s) for s in seeds])
    ax.set_xlabel("Dryden seed")
    ax.set_ylabel("energy_error_J = E* - E_aero [J]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
