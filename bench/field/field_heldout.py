"""The held-out yardsticks of `bench field` (docs/cli.md "bench field", docs/learning.md
"bench field"): offline runs (learner/sim/simulator.py) on a wind no round ran, on the aged plant.

The aged plant is the true one (the `--plant` knobs): a field engineer cannot run it offline, but
the bench can, and that is what says whether a round's theta got back what aging took. The
nominal kw2, the starting theta and the aged plant's DP oracle (controller/planning/oracle.py) do not change
from round to round and run once; each round adds its relearned theta and kw2 on its twin.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dbc.errors import SpecError
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams, check_duration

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


def energy_row(metrics: dict) -> dict:
    """E_elec and the rotor's final kinetic energy [J] of one offline run."""
    return {"energy_elec_J": float(metrics["energy_elec_J"]),
            "ke_end_J": float(metrics["ke_end_J"]), "faults": list(metrics.get("faults", []))}


@dataclass
class HeldOut:
    """One held-out scenario: ``wind`` for ``duration_s`` simulated seconds on the plant with
    ``plant`` knobs, sensor noise on with ``seed``; :attr:`reference` holds the once-only runs."""

    wind: str
    duration_s: float
    plant: str
    seed: int
    reference: dict[str, dict] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.scenario = Scenario(self.wind, self.duration_s,
                                 PlantParams.from_knobs(self.plant, noise=True), seed=self.seed)

    def run(self, controller: str) -> dict:
        """E_elec and KE_end [J] of one controller spec (docs/cli.md, "Controller specs")."""
        return energy_row(self.scenario.run(controller).metrics)

    def run_reference(self, start_controller: str) -> None:
        """The runs every round is compared with: the nominal kw2, the starting theta
        (``start_controller``, e.g. rlmcmc) and the aged plant's oracle (the slow one: a DP over
        the whole wind, ~1.5 min per 600 s here)."""
        self.reference = {"kw2": self.run("kw2"), "start": self.run(start_controller),
                          "oracle": self.run("oracle")}

    def score(self, theta_file: str, twin_file: str) -> dict:
        """A round's rows: its relearned theta and kw2 on its twin (``kw2:twin=``), each with
        ``vs_kw2`` (E_elec / the nominal kw2's) and ``vs_oracle`` ((E_elec + KE_end) / the
        oracle's), beside the reference rows with the same ratios."""
        rows = dict(self.reference)
        rows["rlmcmc"] = self.run(f"rbf:{theta_file}")
        rows["kw2_twin"] = self.run(f"kw2:twin={twin_file}")
        return {name: self.ratios(row) for name, row in rows.items()}

    def ratios(self, row: dict) -> dict:
        """``row`` with its ratios to the nominal kw2 and to the oracle (module docstring)."""
        kw2, oracle = self.reference["kw2"], self.reference["oracle"]
        total = oracle["energy_elec_J"] + oracle["ke_end_J"]
        return dict(row, vs_kw2=row["energy_elec_J"] / kw2["energy_elec_J"],
                    vs_oracle=(row["energy_elec_J"] + row["ke_end_J"]) / total)
