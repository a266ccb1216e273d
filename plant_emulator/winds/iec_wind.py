"""The IEC wind conditions of the wind grammar (docs/wind.md "iec"): U_w(t) [m/s] at hub height
of the NTM and ETM turbulence (on the Kaimal synthesis of plant_emulator.winds.turbulence), the extreme
operating gust (EOG), the extreme coherent gust (ECD, its speed part: a VAWT has no yaw) and the
steady extreme wind (EWM), for the small-turbine classes of IEC 61400-2, with the rotor diameter
and hub height of plant_emulator.params.PlantParams.

``iec:COND,KEY=V,...`` (COND one of CONDITIONS, keys IecWind.KEYS) builds an :class:`IecWind`;
a bad spec, a value outside its range (the constants below) or a transient that does not fit the
run raises SpecError, one line naming the input. CLASSES is the one class table; the formulas
and their editions are in docs/wind.md."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dbc.errors import SpecError
from plant_emulator.params import PlantParams
from plant_emulator.winds.turbulence import kaimal_fluctuation
from plant_emulator.winds.wind_checks import (
    check_wind_samples,
    keyword_values,
    parse_number,
    parse_seed,
    require,
    time_grid,
    within,
)

# IEC 61400-2 small-turbine classes: (V_ref, V_ave) [m/s]; I_15 and a are the same for all four.
CLASSES = {"I": (50.0, 10.0), "II": (42.5, 8.5), "III": (37.5, 7.5), "IV": (30.0, 6.0)}
CLASS_I15 = 0.18
CLASS_A = 2.0
# The turbulence form: "61400-2", sigma_1 = I_15 (15 m/s + a V_hub) / (a + 1), Lambda_1 =
# 0.7 min(z_hub, 30 m), the EOG with beta; "61400-1" (ed.3), sigma_1 = I_ref (0.75 V_hub +
# 5.6 m/s) with I_ref = I_15, Lambda_1 = 0.7 min(z_hub, 60 m), the EOG with V_e1.
FORMS = ("61400-2", "61400-1")
CONDITIONS = ("ntm", "etm", "eog", "ecd", "ewm")

# ---- constants of the standard (docs/wind.md) ---------------------------------------------
NTM_ED3_B_M_S = 5.6                    # 61400-1 ed.3 NTM: sigma_1 = I_ref (0.75 V_hub + b)
ETM_C_M_S = 2.0                        # 61400-1 ed.3 ETM: c
EWM_E50_FACTOR = 1.4                   # V_e50 = 1.4 V_ref at hub height
EWM_E1_FACTOR = 0.8                    # V_e1 = 0.8 V_e50
EOG_ED2 = {1: (4.8, 10.5), 50: (6.4, 14.0)}  # 61400-2 form: years -> (beta, T [s])
EOG_ED3_T_S = 10.5                     # 61400-1 ed.3: T, V_gust = min(1.35 (V_e1 - V_hub), ...)
EOG_ED3_SIGMA_FACTOR = 3.3
EOG_ED3_VE1_FACTOR = 1.35
ECD_V_CG_M_S = 15.0                    # coherent gust amplitude
ECD_T_S = 10.0                         # its rise time
KAIMAL_L_FACTOR = 8.1                  # Kaimal integral scale L_1 = 8.1 Lambda_1
T0_DEFAULT_S = 60.0                    # the EOG and ECD start once the rotor runs at v_hub

# ---- valid ranges (inclusive; docs/wind.md "Valid ranges") --------------------------------
V_HUB_MIN_M_S = 1.0                    # v_hub within 1 m/s .. V_HUB_MAX_SHARE V_ref of the class
V_HUB_MAX_SHARE = 0.5                  # 25 m/s for class I, the usual cut-out
S_V_REF_RANGE_M_S = (10.0, 70.0)
S_V_AVE_RANGE_M_S = (1.0, 15.0)
S_I15_RANGE = (0.05, 0.35)             # the Kaimal intensities of plant_emulator.winds.turbulence
S_A_RANGE = (0.0, 5.0)
YEARS = (1, 50)                        # recurrence period of the EOG and EWM [years]


@dataclass(frozen=True)
class IecWind:
    """One IEC wind condition at hub height, sampled at the plant step (docs/wind.md).

    Fields: condition (ntm, etm, eog, ecd, ewm), the class's v_ref_m_s, v_ave_m_s, i15, a, the
    hub wind v_hub_m_s (0 for ewm), the transient's start t0_s, the turbulence seed (None: no
    turbulence on eog and ecd), form (FORMS), years (1 or 50), the rotor diameter and hub height.
    """

    spec: str
    condition: str
    v_ref_m_s: float
    v_ave_m_s: float
    i15: float
    a: float
    v_hub_m_s: float
    t0_s: float
    seed: int | None
    form: str
    years: int
    rotor_diameter_m: float
    hub_height_m: float

    S_KEYS = ("v_ref", "v_ave", "i15", "a")
    KEYS = {"ntm": ("class", "v_hub", "seed", "form", *S_KEYS),
            "etm": ("class", "v_hub", "seed", "form", *S_KEYS),
            "eog": ("class", "v_hub", "t0", "seed", "form", "years", *S_KEYS),
            "ecd": ("class", "v_hub", "t0", "seed", "form", *S_KEYS),
            "ewm": ("class", "years", "v_ref")}

    @classmethod
    def parse(cls, spec: str, args: str) -> IecWind:
        """The condition ``iec:COND,KEY=V,...`` names; SpecError (one line) if anything is bad."""
        items = args.split(",")
        condition = items[0].strip()
        if condition not in CONDITIONS:
            raise SpecError(f"wind spec {spec!r}: unknown IEC condition {condition!r} "
                            f"(conditions: {', '.join(CONDITIONS)})")
        keys = cls.KEYS[condition]

        def convert(key: str, text: str) -> str | float | int:
            if key in ("class", "form"):
                return text.strip()
            return parse_seed(spec, text) if key == "seed" else parse_number(spec, key, text)

        values = keyword_values(spec, items[1:], keys, convert)
        name = values.get("class", "")
        if name == "S":
            needed = [k for k in keys if k in cls.S_KEYS and k != "a" and k not in values]
            if needed:
                raise SpecError(f"wind spec {spec!r}: class=S needs {', '.join(needed)}")
            v_ref, v_ave = values["v_ref"], values.get("v_ave", 0.0)
            i15, a = values.get("i15", CLASS_I15), values.get("a", CLASS_A)
            within(spec, "v_ref", v_ref, *S_V_REF_RANGE_M_S, "m/s")
            if condition != "ewm":
                within(spec, "v_ave", v_ave, *S_V_AVE_RANGE_M_S, "m/s")
                within(spec, "i15", i15, *S_I15_RANGE)
                within(spec, "a", a, *S_A_RANGE)
        elif name in CLASSES:
            given = [k for k in cls.S_KEYS if k in values]
            if given:
                raise SpecError(f"wind spec {spec!r}: {given[0]} is set by class {name}; "
                                "only class=S takes it")
            (v_ref, v_ave), i15, a = CLASSES[name], CLASS_I15, CLASS_A
        else:
            raise SpecError(f"wind spec {spec!r}: " + (
                f"unknown class {name!r} (classes: {', '.join(CLASSES)}, S)" if name
                else f"missing required key class (classes: {', '.join(CLASSES)}, S)"))
        form = values.get("form", FORMS[0])
        if form not in FORMS:
            raise SpecError(f"wind spec {spec!r}: unknown form {form!r} (forms: "
                            f"{', '.join(FORMS)})")
        years = values.get("years", YEARS[0])
        require(spec, "years", years, years in YEARS, "1 or 50")
        if condition == "eog" and form == "61400-1":
            require(spec, "years", years, years == 1,
                    "1 with form=61400-1 (the edition's EOG is the 1-year gust)")
        v_hub = 0.0
        if condition != "ewm":
            if "v_hub" not in values:
                raise SpecError(f"wind spec {spec!r}: missing required key v_hub")
            v_hub = values["v_hub"]
            within(spec, "v_hub", v_hub, V_HUB_MIN_M_S, V_HUB_MAX_SHARE * v_ref,
                   "m/s (the class's 1 m/s .. V_ref / 2)")
        t0 = values.get("t0", T0_DEFAULT_S)
        require(spec, "t0", t0, t0 >= 0.0, ">= 0 s")
        seed = values.get("seed", 0 if condition in ("ntm", "etm") else None)
        plant = PlantParams()
        return cls(spec, condition, v_ref, v_ave, i15, a, v_hub, t0, seed, form, int(years),
                   2.0 * plant.r_r_m, plant.hub_height_m)

    # ---- the standard's figures -----------------------------------------------------------
    @property
    def sigma_ntm_m_s(self) -> float:
        """NTM sigma_1 [m/s] of the form at v_hub."""
        if self.form == "61400-2":
            return self.i15 * (15.0 + self.a * self.v_hub_m_s) / (self.a + 1.0)
        return self.i15 * (0.75 * self.v_hub_m_s + NTM_ED3_B_M_S)

    @property
    def sigma_etm_m_s(self) -> float:
        """ETM sigma_1 [m/s] of 61400-1 ed.3 at v_hub, I_ref = I_15 (both forms)."""
        c = ETM_C_M_S
        return c * self.i15 * (0.072 * (self.v_ave_m_s / c + 3.0) * (self.v_hub_m_s / c - 4.0)
                               + 10.0)

    @property
    def sigma_m_s(self) -> float:
        """The turbulence's sigma_1 [m/s]: ETM for etm, else NTM."""
        return self.sigma_etm_m_s if self.condition == "etm" else self.sigma_ntm_m_s

    @property
    def lambda1_m(self) -> float:
        """Turbulence scale parameter Lambda_1 [m] of the form at the hub height."""
        return 0.7 * min(self.hub_height_m, 30.0 if self.form == "61400-2" else 60.0)

    @property
    def v_e50_m_s(self) -> float:
        """Steady 50-year extreme wind at hub height [m/s]."""
        return EWM_E50_FACTOR * self.v_ref_m_s

    @property
    def v_e1_m_s(self) -> float:
        """Steady 1-year extreme wind at hub height [m/s]."""
        return EWM_E1_FACTOR * self.v_e50_m_s

    @property
    def v_gust_m_s(self) -> float:
        """EOG magnitude V_gust [m/s] of the form and recurrence period."""
        reduced = self.sigma_ntm_m_s / (1.0 + 0.1 * self.rotor_diameter_m / self.lambda1_m)
        if self.form == "61400-2":
            return EOG_ED2[self.years][0] * reduced
        return min(EOG_ED3_VE1_FACTOR * (self.v_e1_m_s - self.v_hub_m_s),
                   EOG_ED3_SIGMA_FACTOR * reduced)

    @property
    def transient_s(self) -> float:
        """Length [s] of the condition's transient from t0: the EOG's T, the ECD's rise, else 0."""
        if self.condition == "eog":
            return EOG_ED2[self.years][1] if self.form == "61400-2" else EOG_ED3_T_S
        return ECD_T_S if self.condition == "ecd" else 0.0

    def sample(self, duration_s: float, dt_s: float) -> np.ndarray:
        """The condition at t_k [m/s], clipped at 0; SpecError if the transient does not fit in
        the run or a sample leaves the model's range."""
        t = time_grid(self.spec, duration_s, dt_s)
        if self.transient_s:
            require(self.spec, "t0", self.t0_s, self.t0_s + self.transient_s <= duration_s,
                    f"<= {duration_s - self.transient_s:g} s (the {self.condition}'s "
                    f"{self.transient_s:g} s from t0 within the run's {duration_s:g} s)")
        tau = np.clip(t - self.t0_s, 0.0, self.transient_s) / (self.transient_s or 1.0)
        if self.condition == "eog":
            u = self.v_hub_m_s - 0.37 * self.v_gust_m_s * (
                np.sin(3.0 * math.pi * tau) * (1.0 - np.cos(2.0 * math.pi * tau)))
        elif self.condition == "ecd":
            u = self.v_hub_m_s + 0.5 * ECD_V_CG_M_S * (1.0 - np.cos(math.pi * tau))
        elif self.condition == "ewm":
            u = np.full(len(t), self.v_e1_m_s if self.years == 1 else self.v_e50_m_s)
        else:
            u = np.full(len(t), self.v_hub_m_s)
        if self.seed is not None:
            u = u + kaimal_fluctuation(len(t), dt_s, self.sigma_m_s,
                                       KAIMAL_L_FACTOR * self.lambda1_m, self.v_hub_m_s, self.seed)
        return check_wind_samples(f"wind {self.spec!r}", np.maximum(u, 0.0), dt_s)
