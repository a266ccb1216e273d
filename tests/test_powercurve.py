"""`bench powercurve` (learner/powercurve/): the AEP formula by hand, bins and flags on a synthetic
bench log, kw2's binned curve from NTM winds against its steady curve (docs/power-curve.md,
"The 2 % check"), and bad input (one line, exit status 2, nothing written)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.cli import main
from learner.powercurve.bins import BinSettings, aep
from learner.powercurve.report import measure
from learner.powercurve.sources import simulate_run
from learner.powercurve.steady import kw2_steady, optimum_steady
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams, rated_wind_m_s


def rayleigh(v, v_ave):
    return 1.0 - math.exp(-math.pi / 4.0 * (v / v_ave) ** 2)


def test_aep_of_a_flat_curve_is_the_hand_computation():
    u = np.arange(3.0, 10.01, 0.5)
    s = BinSettings(cut_out_m_s=25.0)
    a = aep(u, np.full(u.size, 100.0), 8.0, s)
    # first trapezoid from (2.5 m/s, 0 W) to (3 m/s, 100 W), then 100 W to 10 m/s
    hand = 8760.0 * ((rayleigh(3.0, 8) - rayleigh(2.5, 8)) * 50.0
                     + (rayleigh(10.0, 8) - rayleigh(3.0, 8)) * 100.0)
    assert a["measured_Wh"] == pytest.approx(hand, rel=1e-12)
    tail = 8760.0 * (rayleigh(25.0, 8) - rayleigh(10.0, 8)) * 100.0
    assert a["extrapolated_Wh"] == pytest.approx(hand + tail, rel=1e-12)
    assert a["measured_incomplete"] == (hand < 0.95 * (hand + tail))


def test_steady_curves_are_the_simulator_at_constant_wind():
    plant = PlantParams().without_noise()
    for u in (5.0, 9.0, 12.0):
        r = Scenario(f"step:{u:g}", 120.0, plant).run("kw2", record=True)
        omega, p = kw2_steady(u)
        assert r.column("omega_rad_s")[-1] == pytest.approx(omega[0], rel=1e-3)
        assert r.column("p_elec_w")[-500:].mean() == pytest.approx(p[0], rel=1e-3)
        assert optimum_steady(u)[1][0] >= p[0] - 1e-9  # the optimum is a ceiling


# ---- a synthetic bench log: 1 s periods of known wind and power --------------------------------

# (U_w [m/s], V_L [V], I_L [A]) per 1 s period; None: PlantMeasB lost for that period
PERIODS = ([(5.1, 24.0, 2.0), (5.1, 26.0, 2.0)] * 5 + [(6.05, 40.0, 2.0)] * 4 + [None]
           + [(7.0, 30.0, 3.0)] * 2)


def write_log(path, periods=PERIODS, with_b=True):
    import can

    from bench.recorder.recorder import McapRecorder
    from dbc.codec import Encoder
    from dbc.database import database

    enc = Encoder()
    with McapRecorder(path, database(), {"wind": "synthetic"}) as rec:
        for k in range(100 * len(periods)):
            period = periods[k // 100]
            u, v, i = period or periods[0]
            frames = [enc.encode("PlantStatus", {"PlantMode": 1, "Faults": 0, "Tick": k,
                                                 "TimingMode": 1}),
                      enc.encode("PlantMeasA", {"U_w": u, "Omega_r": 10.0,
                                                "MeasA_Tick16": k & 0xFFFF})]
            if with_b and period is not None:
                frames.append(enc.encode("PlantMeasB", {"I_L": i, "V_L": v,
                                                        "MeasB_Tick16": k & 0xFFFF}))
            for msg in frames:
                msg.timestamp = 1.0 + k * 0.01
                rec.write(can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                                      data=msg.data, is_extended_id=False))


RULES = ["--average-s", "1", "--skip-s", "0", "--min-count", "3", "--upper", "7"]


@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("pc") / "synthetic.mcap"
    write_log(path)
    return path


def test_bins_and_flags_of_a_synthetic_log(synthetic_log, tmp_path, capsys):
    out = tmp_path / "pc"
    assert main(["powercurve", "--log", str(synthetic_log), "--out", str(out), *RULES,
                 "--vave", "6"]) == 0
    assert {p.name for p in out.iterdir()} == {"powercurve.csv", "powercurve.json",
                                              "powercurve.md", "powercurve.png"}

    def no_nan(text):
        raise AssertionError(f"{text} in strict JSON")

    doc = json.loads((out / "powercurve.json").read_text(), parse_constant=no_nan)
    assert doc["averages"] == len(PERIODS) - 1  # the period without PlantMeasB is left out
    bins = {b["centre_m_s"]: b for b in doc["bins"]}
    assert list(bins) == [5.0, 6.0, 7.0]
    b5, b6, b7 = bins[5.0], bins[6.0], bins[7.0]
    assert (b5["count"], b6["count"], b7["count"]) == (10, 4, 2)
    assert b5["mean_u_m_s"] == pytest.approx(5.1) and b5["mean_p_w"] == pytest.approx(50.0)
    sd = float(np.std([48.0, 52.0] * 5, ddof=1))
    assert b5["sd_p_w"] == pytest.approx(sd) and b5["se_p_w"] == pytest.approx(sd / math.sqrt(10))
    assert b6["sd_p_w"] == pytest.approx(0.0, abs=1e-9)
    assert b5["cp"] == pytest.approx(50.0 / (0.5 * 1.2 * 1.0 * 5.1**3))  # A = 2 r_r l_b = 1 m^2
    assert [b["complete"] for b in (b5, b6, b7)] == [True, True, False]
    assert [b["in_curve"] for b in (b5, b6, b7)] == [True, True, False]
    assert doc["database_complete"] is False and "bin 5.5 m/s holds 0 of 3" in doc["database_reason"]
    assert b5["kw2_steady_w"] == pytest.approx(kw2_steady(5.1)[1][0])
    # the AEP of the curve (5.1 m/s, 50 W), (6.05 m/s, 80 W) for V_ave 6, by hand
    a = doc["aep"]["V_ave 6"]
    f = [rayleigh(v, 6.0) for v in (4.6, 5.1, 6.05, 25.0)]
    hand = 8760.0 * ((f[1] - f[0]) * 25.0 + (f[2] - f[1]) * 65.0) / 1e3
    assert a["measured_kWh"] == pytest.approx(hand, rel=1e-9)
    assert a["extrapolated_kWh"] == pytest.approx(hand + 8760.0 * (f[3] - f[2]) * 80.0 / 1e3)
    assert set(doc["aep"]) == {"class I", "class II", "class III", "class IV", "V_ave 6"}
    csv_rows = (out / "powercurve.csv").read_text().splitlines()
    assert len(csv_rows) == 4 and csv_rows[0].startswith("bin_m_s,")
    assert "| 7 | 2 |" in (out / "powercurve.md").read_text()


# ---- kw2 from NTM winds against its steady curve --------------------------------------------------

SPEEDS = [3.0 + 0.5 * k for k in range(25)]


def kw2_bins(wind_class: str, seeds: int = 2) -> list[dict]:
    runs = [simulate_run("kw2", f"iec:ntm,class={wind_class},v_hub={v:g},seed={s}", s)
            for s in range(1, seeds + 1) for v in SPEEDS]
    return measure(runs, BinSettings(), {"what": wind_class})["bins"]


def test_kw2_binned_curve_matches_its_steady_curve_within_2_percent():
    """The check of issue 26 (docs/power-curve.md "The 2 % check"): in the weakest NTM the wind
    grammar allows (I_15 = 0.05), every complete bin up to the current limit is within 2 % of
    kw2's steady curve taken through the same winds and averages."""
    bins = [b for b in kw2_bins("S,v_ref=50,v_ave=10,i15=0.05")
            if b["complete"] and b["mean_u_m_s"] <= rated_wind_m_s()]
    assert bins[0]["centre_m_s"] == 3.0 and len(bins) == 16
    for b in bins:
        assert abs(b["mean_p_w"] / b["kw2_quasi_steady_w"] - 1.0) < 0.02, b


def test_class_ii_turbulence_lifts_the_binned_curve_above_the_steady_curve():
    """The standard's known bias: with class II's NTM (I_15 = 0.18) the 1 min means of a cubic
    power lie well above the steady curve at the mean wind below rated (measured +5..+14 %)."""
    bins = [b for b in kw2_bins("II") if b["complete"] and 3.0 <= b["centre_m_s"] <= 10.0]
    assert len(bins) == 15
    for b in bins:
        assert b["mean_p_w"] / b["kw2_steady_w"] - 1.0 > 0.02, b


# ---- bad input -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bad_logs(tmp_path_factory):
    from bench.recorder.recorder import McapRecorder
    from dbc.database import database

    d = tmp_path_factory.mktemp("bad")
    McapRecorder(d / "empty.mcap", database(), {"wind": "none"}).close()
    write_log(d / "no_b.mcap", with_b=False)
    (d / "text.mcap").write_text("not a log\n")
    return d


@pytest.mark.parametrize("args, words", [
    ([], "give --log FILE.mcap or --controller SPEC"),
    (["--log", "{d}/missing.mcap"], "no such file"),
    (["--log", "{d}/text.mcap"], "not an MCAP file"),
    (["--log", "{d}/empty.mcap"], "no decoded PlantMeasA"),
    (["--log", "{d}/no_b.mcap", *RULES], "no decoded PlantMeasB"),
    (["--log", "{log}"], "no whole averaging period of 60 s"),
    (["--log", "{log}", "--controller", "kw2"], "not both"),
    (["--log", "{log}", "--class", "II"], "belong to --controller"),
    (["--controller", "kw2", "--class", "V"], "invalid choice: 'V'"),
    (["--controller", "kw3"], "unknown controller 'kw3'"),
    (["--controller", "kw2", "--bin-width", "0"], "must be > 0 m/s"),
    (["--controller", "kw2", "--bin-width", "-0.5"], "must be > 0 m/s"),
    (["--controller", "kw2", "--average-s", "nan"], "must be > 0 s"),
    (["--controller", "kw2", "--vave", "inf"], "must be > 0 m/s"),
    (["--controller", "kw2", "--hours", "nan"], "must be > 0 simulated hours"),
    (["--controller", "kw2", "--skip-s", "-1"], "must be >= 0 s"),
])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(bad_logs, synthetic_log, tmp_path,
                                                         capsys, args, words):
    out = tmp_path / "out"
    argv = [a.format(d=bad_logs, log=synthetic_log) for a in args]
    capsys.readouterr()
    try:
        status = main(["powercurve", "--out", str(out), *argv])
    except SystemExit as exc:  # argparse's own one-line errors
        status = exc.code
    assert status == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("bench powercurve: error:") and words in err, err
    assert not out.exists()
