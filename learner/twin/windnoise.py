"""The logged windows' wind with extra anemometer noise: the perturbed inputs of SIMEX.

learner.twin.identify refits on the same windows with extra white noise of variance lam sd^2 [m^2/s^2]
on the logged readings and extrapolates its estimates to lam = -1 (no noise; docs/learning.md
"Identifying the twin", which says why the gain is not re-estimated). The extra noise goes
through the SAME zero-phase filter that reconstructed the windows' wind, with the gain computed
once from the logged readings (:func:`learner.logs.logwindows.wind_gain`, applied by
:func:`learner.logs.logwindows.apply_gain`), so that the noise reaching the fit grows as (1 + lam)
sd^2 and at lam = 0 the perturbed wind is the windows' own. A window with ticks without U_w
raises SpecError."""

from __future__ import annotations

import numpy as np

from dbc.errors import SpecError
from learner.logs.logwindows import DT_TICK_S, LoggedRun, Window, apply_gain, wind_gain
from plant_emulator.params import PlantParams
from plant_emulator.winds.wind import FileWind


def _stretches(present: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate(([0], present.astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


class WindPerturber:
    """The windows' 1 ms wind rebuilt from their runs' readings plus extra noise.

    For each run, the contiguous stretches of logged U_w that hold a window are filtered with
    their own gain (:func:`wind_gain` of the logged readings, ``smoothing`` as the windows were
    cut); :meth:`winds` returns the windows' winds, concatenated as learner.twin.fit_data.fit_data
    concatenates them, with extra white noise of SD ``extra_sd`` [m/s] added to the readings.
    """

    def __init__(self, runs: list[LoggedRun], windows: list[Window], smoothing: str = "spectral",
                 plant: PlantParams | None = None):
        plant = plant or PlantParams()
        self.dt = plant.dt_plant_s
        self.quantum = plant.quant.u_w_m_s
        self.runs = runs
        self.windows = windows
        self.noise_sd = [r.noise_sd_m_s for r in runs]
        self.place: list[tuple[int, int, int]] = []   # (run, stretch start, window offset in it)
        self.gains: dict[tuple[int, int], tuple[int, object]] = {}
        stretches = {}
        for w in windows:
            run = runs[w.run]
            if w.run not in stretches:
                stretches[w.run] = _stretches(np.isfinite(run.u_w_m_s))
            a = w.start_tick - run.first_tick
            for s, e in stretches[w.run]:
                if s <= a and a + w.n_ticks <= e:
                    break
            else:
                raise SpecError(f"window at {w.start_s:g} s of run {w.run} has ticks without U_w")
            key = (w.run, s)
            if key not in self.gains:
                self.gains[key] = (e, wind_gain(run.u_w_m_s[s:e], DT_TICK_S, self.noise_sd[w.run],
                                                self.quantum, smoothing))
            self.place.append((w.run, s, a - s))

    @property
    def noisy(self) -> bool:
        """True when some run's anemometer has noise (otherwise there is nothing to correct)."""
        return any(sd > 0 for sd in self.noise_sd)

    def tick_winds(self, extra_sd: float = 0.0, rng: np.random.Generator | None = None
                   ) -> list[np.ndarray]:
        """Each window's wind at its ticks [m/s], extra noise SD extra_sd times the run's
        anemometer SD added to the readings (one draw per run stretch from ``rng``)."""
        filtered = {}
        for key, (e, gain) in self.gains.items():
            run_i, s = key
            u = np.array(self.runs[run_i].u_w_m_s[s:e], dtype=float)
            if extra_sd > 0:
                u += extra_sd * self.noise_sd[run_i] * rng.standard_normal(u.size)
            filtered[key] = apply_gain(u, gain, DT_TICK_S)
        return [filtered[(r, s)][off:off + w.n_ticks]
                for (r, s, off), w in zip(self.place, self.windows)]

    def winds(self, extra_sd: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
        """The windows' winds at the plant step, concatenated (as fit_data's FitData.wind)."""
        parts = []
        for u, w in zip(self.tick_winds(extra_sd, rng), self.windows):
            t = np.arange(w.n_ticks) * DT_TICK_S
            wind = FileWind(w.wind.spec, w.wind.path, t, u)
            parts.append(wind.sample((w.n_ticks - 1) * DT_TICK_S, self.dt))
        return np.ascontiguousarray(np.concatenate(parts))
