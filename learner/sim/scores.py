"""The scores every report shares: a run's energy [J], its ratio to the DP oracle's ("vs
oracle"), and held-out scoring (controllers run offline on winds no training used).

:func:`energy_J` is E_elec, plus with ``with_ke`` the rotor's kinetic energy gained over the run
(KE_end - KE_start; the oracle maximises E_elec + KE_end from rest); :func:`vs_oracle` is one
run's energy over the oracle's with the same ``with_ke``. :func:`heldout_energies` runs each
controller spec on each scenario and sums E_elec and KE_end per controller; bench field, bench
fleet relearn and learner.relearn.relearn score with these. :func:`check_heldout_s` is the rule
for a held-out duration (SpecError naming the setting). Which table uses which: docs/learning.md
"Decisions", "vs oracle"."""

from __future__ import annotations

from dbc.errors import SpecError
from learner.sim.simulator import Scenario
from plant_emulator.params import check_duration

# a held-out run starts the rotor from rest: on the default held-out wind the shipped rlmcmc
# draws no current in its first 5 s, so a shorter run has nothing to score (docs/cli.md)
HELDOUT_MIN_S = 10.0


def check_heldout_s(value: float, what: str) -> float:
    """``value`` [s] if it is a held-out duration that can be scored (at least HELDOUT_MIN_S and
    within the memory check), else SpecError naming ``what``."""
    value = check_duration(value, what)
    if value < HELDOUT_MIN_S:
        raise SpecError(f"{what} must be >= {HELDOUT_MIN_S:g} s: a held-out run starts from "
                        f"rest and {value:g} s is all spin-up, nothing to score")
    return value


def energy_J(metrics: dict, with_ke: bool, ke_start_J: float = 0.0) -> float:
    """E_elec [J] of a run's metrics, plus with ``with_ke`` KE_end - ``ke_start_J`` [J]."""
    energy = metrics["energy_elec_J"]
    return energy + metrics["ke_end_J"] - ke_start_J if with_ke else energy


def vs_oracle(metrics: dict, oracle: dict, with_ke: bool) -> float:
    """"vs oracle": :func:`energy_J` of a run over the oracle run's, both ``with_ke`` or not."""
    return energy_J(metrics, with_ke) / energy_J(oracle, with_ke)


def energy_row(metrics: dict) -> dict:
    """E_elec and the rotor's final kinetic energy [J] of one offline run, and its faults."""
    return {"energy_elec_J": float(metrics["energy_elec_J"]),
            "ke_end_J": float(metrics["ke_end_J"]), "faults": list(metrics.get("faults", []))}


def heldout_energies(scenarios: list[Scenario], controllers: dict[str, str]) -> dict[str, dict]:
    """{name: :func:`energy_row` summed over ``scenarios``} of each controller spec, run scenario
    by scenario in the order given (docs/cli.md, "Controller specs")."""
    out: dict[str, dict] = {}
    for scenario in scenarios:
        for name, spec in controllers.items():
            row = energy_row(scenario.run(spec).metrics)
            if name not in out:
                out[name] = row
                continue
            total = out[name]
            total["energy_elec_J"] += row["energy_elec_J"]
            total["ke_end_J"] += row["ke_end_J"]
            total["faults"] += row["faults"]
    return out
