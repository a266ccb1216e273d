"""The held-out yardsticks of `bench field` (docs/cli.md "bench field", docs/learning.md
"bench field"): offline runs (learner/sim/simulator.py) on a wind no round ran, on the aged plant.

The aged plant is the true one (the `--plant` knobs): a field engineer cannot run it offline, but
the bench can, and that is what says whether a round's theta got back what aging took. The
nominal kw2, the starting theta and the aged plant's DP oracle (controller/planning/oracle.py) do not change
from round to round and run once; each round adds its relearned theta and kw2 on its twin.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from learner.sim.scores import heldout_energies, vs_oracle
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams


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
        """E_elec and KE_end [J] of one controller spec (learner.sim.scores.heldout_energies)."""
        return heldout_energies([self.scenario], {"run": controller})["run"]

    def run_reference(self, start_controller: str) -> None:
        """The runs every round is compared with: the nominal kw2, the starting theta
        (``start_controller``, e.g. rlmcmc) and the aged plant's oracle (the slow one: a DP over
        the whole wind, ~1.5 min per 600 s here)."""
        self.reference = {"kw2": self.run("kw2"), "start": self.run(start_controller),
                          "oracle": self.run("oracle")}

    def score(self, theta_file: str, twin_file: str) -> dict:
        """A round's rows: its relearned theta and kw2 on its twin (``kw2:twin=``), each with
        ``vs_kw2`` (E_elec / the nominal kw2's) and ``vs_oracle`` ((E_elec + KE_end) / the
        oracle's: learner.sim.scores.vs_oracle with the KE term), beside the reference rows with the same ratios."""
        rows = dict(self.reference)
        rows["rlmcmc"] = self.run(f"rbf:{theta_file}")
        rows["kw2_twin"] = self.run(f"kw2:twin={twin_file}")
        return {name: self.ratios(row) for name, row in rows.items()}

    def ratios(self, row: dict) -> dict:
        """``row`` with its ratios to the nominal kw2 and to the oracle (module docstring)."""
        kw2, oracle = self.reference["kw2"], self.reference["oracle"]
        return dict(row, vs_kw2=row["energy_elec_J"] / kw2["energy_elec_J"],
                    vs_oracle=vs_oracle(row, oracle, with_ke=True))
