"""The text of the reproduction report (`bench reproduce`): report.md from the results."""

from __future__ import annotations

import math


def _f(x, fmt="{:.4f}"):
    return fmt.format(x) if isinstance(x, (int, float)) and math.isfinite(x) else "n/a"


def markdown(r: dict, stage_names, held_ctrls) -> str:
    L = ["# RL-MCMC reproduction report", ""]
    L.append(f"Thetas from `{r['theta_dir']}`; `rlmcmc` = {r['shipped']}. Random winds "
             f"{r['duration_s']:.0f} s, sensor noise on (seed 1). "
             + ("QUICK mode: shortened winds and fewer seeds; not the protocol's numbers." if r["quick"]
                else "Full protocol."))
    L.append("")
    L += [f"## 1. Step 10 m/s onset ({r['onset_s']:.0f} s)", "", "![onset](onset_step10.png)", "",
          "| controller | E_aero [J] | E_elec [J] | eff_aero | eff_elec |", "|---|---|---|---|---|"]
    for c, m in r["onset"].items():
        if "error" in m:
            L.append(f"| {c} | {m['error']} | | | |")
            continue
        L.append(f"| {c} | {m['energy_aero_J']:.0f} | {m['energy_elec_J']:.0f} | "
                 f"{m['efficiency_aero']:.4f} | {m['efficiency_elec']:.4f} |")
    L += ["", f"## 2. The paper's Dryden realistic wind (dryden:seed={r['seeds'][0]})", "",
          "![dryden](dryden_seed1.png)", "",
          "| | E [J] | eff_aero | eff_elec | E_elec / oracle | E_aero / oracle |", "|---|---|---|---|---|---|"]
    d = r["dryden_paper_wind"]
    if "error" not in d.get("kw2", {"error": 1}):
        L.append(f"| wind input E* | {d['kw2']['energy_star_J']:.0f} | 1 | 1 | | |")
    for c, m in d.items():
        if "error" in m:
            L.append(f"| {c} | {m['error']} | | | | |")
            continue
        L.append(f"| {c} | aero {m['energy_aero_J']:.0f} / elec {m['energy_elec_J']:.0f} | "
                 f"{m['efficiency_aero']:.4f} | {m['efficiency_elec']:.4f} | "
                 f"{_f(m.get('ratio_elec_to_oracle'))} | {_f(m.get('ratio_aero_to_oracle'))} |")
    ten = r["ten_seeds"]
    seeds = r["seeds"]
    names = [c for c in ["rlmcmc", "mppt1", "mppt2", "kw2", "oracle", "ddpg"] if c in ten]
    L += ["", f"## 3. {len(seeds)}-seed table: energy_error_J = E* - E_aero [J] (Dryden, seeds "
          f"{seeds[0]}..{seeds[-1]})", "", "![ten](ten_seeds_energy_error.png)", "",
          "| seed | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for s in seeds:
        L.append(f"| {s} | " + " | ".join(_f(ten[c]["per_seed"].get(str(s)), "{:.0f}") for c in names) + " |")
    L.append("| mean | " + " | ".join(f"{ten[c]['mean']:.0f}" for c in names) + " |")
    L.append("| SD | " + " | ".join(f"{ten[c]['sd']:.0f}" for c in names) + " |")
    L.append("| eff_aero mean | " + " | ".join(f"{ten[c]['efficiency_aero']['mean']:.4f}" for c in names) + " |")
    L.append("| eff_elec mean | " + " | ".join(f"{ten[c]['efficiency_elec']['mean']:.4f}" for c in names) + " |")
    L += ["", "## 4. Training stages side by side (Dryden seeds above)", "",
          "| stage | energy_error mean [J] | SD | eff_aero mean | eff_elec mean | eff_elec min |",
          "|---|---|---|---|---|---|"]
    for c in stage_names:
        if c in ten:
            per = r["dryden_seeds"][c]
            mn = min(per[str(s)]["efficiency_elec"] for s in seeds)
            L.append(f"| {c} | {ten[c]['mean']:.0f} | {ten[c]['sd']:.0f} | "
                     f"{ten[c]['efficiency_aero']['mean']:.4f} | "
                     f"{ten[c]['efficiency_elec']['mean']:.4f} | {mn:.4f} |")
    L.append("")
    for name, chk in r["learning_check"].items():
        L.append(f"- {name} beats " + ", ".join(f"{o} on every seed (aero and elec): "
                                                f"{'yes' if v else 'NO'}" for o, v in chk.items()))
    L += ["", "## 5. Held-out winds (never trained on): E_elec ratio to kw2 / to the oracle", "",
          "| wind | " + " | ".join(held_ctrls) + " |", "|---" * (len(held_ctrls) + 1) + "|"]
    for w, row in r["heldout"]["winds"].items():
        cells = []
        for c in held_ctrls:
            m = row.get(c)
            if m is None:
                cells.append("")
            else:
                o = m.get("ratio_elec_to_oracle")
                cells.append(f"{m['ratio_elec_to_kw2']:.3f}" + (f" / {o:.3f}" if o else ""))
        L.append(f"| {w} | " + " | ".join(cells) + " |")
    L += ["", "| group | controller | mean E_elec/kw2 | min | mean E_elec/oracle | min |",
          "|---|---|---|---|---|---|"]
    for g, rows in r["heldout"]["summary"].items():
        for c, s in rows.items():
            L.append(f"| {g} | {c} | {s['ratio_elec_to_kw2_mean']:.4f} | {s['ratio_elec_to_kw2_min']:.4f} | "
                     f"{_f(s.get('ratio_elec_to_oracle_mean'))} | {_f(s.get('ratio_elec_to_oracle_min'))} |")
    p = r["paper"]
    L += ["", "## 6. The paper's numbers beside ours", "",
          "| figure | paper | ours |", "|---|---|---|"]
    if "rlmcmc" in d and "error" not in d["rlmcmc"]:
        L.append(f"| Dryden wind efficiency, RL-MCMC | {p['dryden_eff_rlmcmc']:.0%} | "
                 f"{d['rlmcmc']['efficiency_aero']:.1%} (aero), {d['rlmcmc']['efficiency_elec']:.1%} (elec) |")
        L.append(f"| Dryden wind efficiency, MPPT | {p['dryden_eff_mppt']:.0%} | "
                 f"{d['mppt1']['efficiency_aero']:.1%} (aero), {d['mppt1']['efficiency_elec']:.1%} (elec) |")
    for c in ("rlmcmc", "mppt1", "mppt2"):
        if c in ten:
            L.append(f"| 10-wind energy error {c}, mean / SD [J] | {p['ten_mean'][c]} / {p['ten_sd'][c]} | "
                     f"{ten[c]['mean']:.0f} / {ten[c]['sd']:.0f} |")
    beats = all(ten["rlmcmc"]["per_seed"][k] < ten["mppt1"]["per_seed"][k]
                for k in ten["rlmcmc"]["per_seed"]) if "rlmcmc" in ten and "mppt1" in ten else None
    kw = ten.get("kw2", {}).get("efficiency_elec", {}).get("mean")
    rl = ten.get("rlmcmc", {}).get("efficiency_elec", {}).get("mean")
    L += ["", "What differs and why:", "",
          f"- Ordering: RL-MCMC ({r['shipped']}) has a smaller energy error than P&O mppt1 on "
          + ("every" if beats else "NOT every") + " Dryden seed, as in the paper. The absolute "
          "joules are not comparable: the paper's energy error belongs to its generator, scaling "
          "and wind record; ours integrates E* - E_aero of this plant over our Dryden "
          "realisations (600 s each).",
          "- The paper's 89 % vs 78 % are capture ratios on its own model; ours are given "
          "separately as aero (E_aero/E*, comparable to the paper's) and electrical "
          "(E_elec/E*, after friction and copper losses). Our P&O includes the spec's cut-in "
          "guard and lands near the paper's 78 %.",
          "- The paper does not compare against kw2 (the optimal-torque law with the nominal "
          "model) nor against the DP oracle; here kw2 is within a fraction of a per cent of the "
          "oracle on these winds, so it is the real yardstick"
          + (f": RL-MCMC reaches {rl / kw:.1%} of kw2's mean electrical efficiency on the "
             f"Dryden seeds." if kw and rl else "."),
          "- Training differs where the paper is silent or where this model needs it: the reward "
          "normalisation (per-unit s_t, or the energy reward), sensor noise giving a genuinely "
          "pseudo-marginal J-hat, K parallel chains with the best last-50 mean kept, and stage 3 "
          "site adaptation on training winds (seeds >= 1000). See docs/learning.md.",
          ""]
    L += ddpg_section(r)
    L += gusts_section(r)
    L += [f"Wall time: {r['wall_s']:.0f} s.", ""]
    return "\n".join(L)


def gusts_section(r: dict) -> list[str]:
    """Section 8: the per-class table of the `bench gusts` report given with --gusts."""
    g = r.get("gusts")
    if not g:
        return []
    names = [c for c in ("rlmcmc", "mpc", "oracle")
             if all(c in row["controllers"] for row in g["classes"].values())]
    L = ["## 8. Capturing the gusts: E_elec / kw2 per wind class", "",
         f"From `bench gusts` ({g['source']}/report.md): {g['duration_s']:g} s held-out winds "
         f"(seeds < 1000), sensor noise on, mpc = `{g['mpc']}`, rlmcmc = the shipped theta; "
         "class mean (min); share = the part of the oracle's gain over kw2 each takes.", "",
         "| wind class | " + " | ".join(names) + " | " + " | ".join(
             f"{c} share" for c in names if c != "oracle") + " |",
         "|---" + "|---:" * (2 * len(names) - 1) + "|"]
    for name, row in g["classes"].items():
        cs = row["controllers"]
        cells = [f"{cs[c]['mean']:.4f} ({cs[c]['min']:.4f})" for c in names]
        cells += ["-" if cs[c]["share_of_oracle_gain"] is None
                  else f"{cs[c]['share_of_oracle_gain']:.0%}" for c in names if c != "oracle"]
        L.append(f"| {name} | " + " | ".join(cells) + " |")
    return L + [""]


def ddpg_section(r: dict) -> list[str]:
    """Section 7: the DDPG baseline's rows beside the others, and the training costs."""
    ten, cost = r["ten_seeds"], r.get("training_cost", {})
    if "ddpg" not in ten:
        return []
    names = [c for c in ("ddpg", "rlmcmc", "kw2", "mppt1", "oracle") if c in ten]
    per = r["dryden_seeds"]
    L = ["## 7. The DDPG baseline (docs/ddpg.md)", "",
         "efficiency_elec per Dryden seed:", "",
         "| seed | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for s in r["seeds"]:
        L.append(f"| {s} | " + " | ".join(_f(per[c].get(str(s), {}).get("efficiency_elec"))
                                          for c in names) + " |")
    L.append("| mean | " + " | ".join(f"{ten[c]['efficiency_elec']['mean']:.4f}" for c in names)
             + " |")
    beats = r.get("ddpg_check", {}).get("beats_mppt1_elec_every_seed")
    L += ["", f"- ddpg beats mppt1 in efficiency_elec on every seed: {'yes' if beats else 'NO'}",
          "", "| group | mean E_elec/kw2 of ddpg | min | rlmcmc | mean E_elec/oracle of ddpg |",
          "|---|---|---|---|---|"]
    for g, rows in r["heldout"]["summary"].items():
        d, rl = rows.get("ddpg"), rows.get("rlmcmc", rows.get(r["shipped"]))
        if d:
            L.append(f"| {g} | {d['ratio_elec_to_kw2_mean']:.4f} | {d['ratio_elec_to_kw2_min']:.4f}"
                     f" | {_f((rl or {}).get('ratio_elec_to_kw2_mean'))} | "
                     f"{_f(d.get('ratio_elec_to_oracle_mean'))} |")
    L += ["", "Training cost (environment steps = 10 ms control periods simulated):", "",
          "| learner | wall [s] | env steps |", "|---|---|---|"]
    for name, c in cost.items():
        L.append(f"| {name} | {_f(c.get('wall_s'), '{:.0f}')} | {c.get('env_steps') or 0:,} |")
    return L + [""]
