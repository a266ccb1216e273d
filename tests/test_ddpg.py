"""The DDPG baseline (docs/ddpg.md): the VAWT-v0 env is the bench's plant, a short seeded SB3
training runs and is reproducible, the exported actor evaluated by the numba kernel equals the
torch actor, torch stays out of the controller, and bad input is one line, exit 2.

The bus lockstep identity of ``--controller ddpg:ACTOR.json`` is a row of
tests/test_bus_run.py ``test_lockstep_equals_offline_and_no_frame_lost_or_double_applied``.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from bench.commands.extras import extra_message, missing_modules

if missing_modules("rl"):
    pytest.skip(extra_message("rl", "tests/test_ddpg.py"), allow_module_level=True)

import gymnasium  # noqa: E402
import torch  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from controller.ddpg.actor import (
    OBS_OFFSET,
    OBS_SCALE,
    SHIPPED_ACTOR,
    actor_policy,
    layers_policy,
    load_actor,
)
from controller.ddpg.actor_kernel import actor_output, guard_gain
from controller.kernels import policy_step
from controller.policies import kw2_policy
from learner.ddpg.ddpg import DdpgConfig, actor_layers, make_model, train_ddpg
from learner.ddpg.gym_env import ENV_ID, VAWTEnv
from learner.sim.evaluate import Case, run_case
from learner.sim.simulator import Scenario
from plant_emulator.params import PlantParams
from tests.actor_files import random_actor

ROOT = Path(__file__).resolve().parents[1]


def test_env_is_registered_and_passes_gymnasiums_checker():
    env = gymnasium.make(ENV_ID, wind="step:9", plant="inertia=1.1", reward="paper",
                         duration_s=2.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings count as failures
        check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (6,) and obs.dtype == np.float32 and info["wind"] == "step:9"
    assert env.action_space.shape == (1,) and env.action_space.low[0] == -1.0


def test_kw2_through_the_env_gives_bench_simulates_energies(cli):
    """Same wind, noise seed and policy kernel: the env's energies are simulate's (exact)."""
    wind, seconds, seed = "dryden:seed=3", 20.0, 5
    env = gymnasium.make(ENV_ID, wind=wind, duration_s=seconds, noise_seed=seed)
    core = env.unwrapped
    policy = kw2_policy(core.plant)
    st = policy.initial_state()
    env.reset(seed=0)
    done, k = False, 0
    while not done:
        i_ref = policy_step(policy.kind, policy.prm, st, k, core.measurement, core.estimates)
        _, _, terminated, truncated, info = env.step(np.array([2.0 * i_ref / core.i_max - 1.0]))
        done, k = terminated or truncated, k + 1
    assert truncated and not terminated and k == 2000
    status, out, _ = cli("simulate", "--wind", wind, "--controller", "kw2", "--duration",
                         str(seconds), "--seed", str(seed), "--json")
    ref = json.loads(out)
    assert status == 0
    for key in ("energy_elec_J", "energy_aero_J", "energy_star_J", "ke_end_J", "max_omega_rad_s"):
        assert info["metrics"][key] == pytest.approx(ref[key], rel=1e-3), key
        assert info["metrics"][key] == ref[key], key  # in fact bit for bit


def test_env_steps_at_least_20000_per_second():
    env = gymnasium.make(ENV_ID, duration_s=700.0)  # 70 000 ticks: room for the 60 001 steps
    env.reset(seed=1)
    action = np.array([0.1], dtype=np.float32)
    env.step(action)
    best = 0.0
    for _ in range(3):  # best of three: a loaded machine's stalls are not the env's
        t0 = time.perf_counter()
        for _ in range(20_000):
            env.step(action)
        best = max(best, 20_000 / (time.perf_counter() - t0))
    assert best >= 20_000, best


def test_protection_trip_terminates_and_training_resets_are_seeded():
    env = VAWTEnv(wind="step:12", duration_s=5.0, omega0_range=(39.0, 39.5))
    env.reset(seed=1)
    for k in range(500):
        _, _, terminated, truncated, info = env.step(np.array([-1.0]))  # no load: overspeed
        if terminated:
            break
    assert terminated and not truncated and "overspeed" in info["metrics"]["faults"]
    guarded = VAWTEnv(wind="step:8", duration_s=0.5, cut_in_rad_s=5.0, inputs="four")
    obs, _ = guarded.reset(seed=1)
    for _ in range(20):  # from 1 rad/s: full current asked, none drawn below the cut-in
        obs, *_ = guarded.step(np.array([1.0]))
    assert guarded.metrics()["energy_elec_J"] == 0.0 and obs[2] == obs[3] == 0.0
    train = VAWTEnv(duration_s=1.0)
    first = [train.reset(seed=7)] + [train.reset() for _ in range(2)]
    again = VAWTEnv(duration_s=1.0)
    second = [again.reset(seed=7)] + [again.reset() for _ in range(2)]
    winds = [info["wind"] for _, info in first]
    assert winds == [info["wind"] for _, info in second] and len(set(winds)) == 3
    assert all(int(w.rsplit("seed=", 1)[1]) >= 1000 for w in winds)
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(first, second))


def test_the_soft_start_guard_is_the_same_in_the_env_and_the_actor_kernel(tmp_path):
    """cut_in .. cut_full: the actor's current scaled by (omega - cut_in) / (cut_full - cut_in);
    the env with the actor's actions gives bench simulate's energies bit for bit."""
    assert [guard_gain(w, 5.0, 12.0) for w in (4.99, 5.0, 8.5, 12.0, 30.0)] == [0, 0, 0.5, 1, 1]
    assert [guard_gain(w, 5.0, 5.0) for w in (4.99, 5.0, 6.0)] == [0, 1, 1]  # the plain step
    doc = json.loads(random_actor(tmp_path / "a.json").read_text())
    doc["layers"][1]["bias"] = [1.0]  # a high current (~8.5 A), which the ramp scales down
    path = tmp_path / "guarded.json"
    path.write_text(json.dumps({**doc, "cut_in_rad_s": 5.0, "cut_full_rad_s": 12.0}))
    policy = actor_policy(path)
    wind, seconds, seed = "step:9", 30.0, 5
    env = VAWTEnv(wind=wind, duration_s=seconds, noise_seed=seed, cut_in_rad_s=5.0,
                  cut_full_rad_s=12.0)
    env.reset(seed=0)
    ramped, done = 0, False
    while not done:
        a = actor_output(policy.prm, env.estimates)
        ramped += 5.0 < env.measurement[1] < 12.0
        _, _, terminated, truncated, info = env.step(np.array([a]))
        done = terminated or truncated
    ref = Scenario(wind, seconds, seed=seed).run(policy).metrics
    assert ramped > 50 and ref["energy_elec_J"] > 0.0
    for key in ("energy_elec_J", "energy_aero_J", "ke_end_J", "max_omega_rad_s"):
        assert info["metrics"][key] == ref[key], key
    step = Scenario(wind, seconds, seed=seed).run(actor_policy(tmp_path / "a.json")).metrics
    assert step["energy_elec_J"] != ref["energy_elec_J"]  # without cut_full: another run


def test_a_short_seeded_ddpg_training_is_reproducible(tmp_path):
    cfg = dict(episodes=3, episode_s=0.5, eval_every=2, progress=False, seed=4,
               validation_winds=("dryden:seed=1500", "kaimal:mean=7,ti=0.25,seed=1501"),
               validation_s=20.0, cut_full_rad_s=12.0)
    docs = [train_ddpg(DdpgConfig(**cfg), tmp_path / name) for name in ("a", "b")]
    assert docs[0]["episodes"] == 3 and docs[0]["env_steps"] == 150
    assert docs[0]["layers"] == docs[1]["layers"]  # same seed, same actor
    layers, doc = load_actor(tmp_path / "a" / "ddpg_actor.json")
    assert [w.shape for w, _ in layers] == [(64, 6), (64, 64), (1, 64)]
    assert doc["seed"] == 4 and doc["hyperparameters"]["critic_lr"] == 1e-4
    history = json.loads((tmp_path / "a" / "ddpg_training.json").read_text())
    sigmas = [e["sigma"] for e in history["history"]]
    assert sigmas[-1] == pytest.approx(0.1 * (1 - 1e-4) ** 150)  # the decay, once per step
    # selection: the worst margin of efficiency_elec over mppt1's on the validation winds
    mppt1 = [run_case(Case(w, 20.0, "mppt1", 101))["efficiency_elec"]
             for w in cfg["validation_winds"]]
    for v in history["validations"]:
        assert v["score"] == min(e - m for e, m in zip(v["efficiency_elec"], mppt1))
    assert doc["validation_score"] == max(v["score"] for v in history["validations"])
    assert doc["cut_in_rad_s"] == 5.0 and doc["cut_full_rad_s"] == 12.0


def test_exported_actor_in_numba_equals_the_torch_actor():
    env = VAWTEnv(duration_s=1.0)
    model, _ = make_model(DdpgConfig(seed=2), env)
    model.actor.mu[-2].bias.data += 0.3  # off the origin, so tanh is not near 0 everywhere
    layers = actor_layers(model)
    obs = np.random.default_rng(1).uniform(-1.5, 1.5, (200, 6))
    with torch.no_grad():
        want = model.actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()[:, 0]
    prm = layers_policy(layers).prm
    est = obs / OBS_SCALE + OBS_OFFSET  # the observations as raw estimator outputs
    got = np.array([actor_output(prm, e) for e in est])
    assert np.max(np.abs(got - want)) < 1e-5
    policy = layers_policy(layers, PlantParams())
    i_ref = policy_step(policy.kind, policy.prm, policy.initial_state(), 0, np.zeros(4), est[0])
    assert i_ref == pytest.approx((want[0] + 1.0) / 2.0 * 10.0, abs=1e-4)


def test_torch_stays_out_of_the_controller_and_the_bus_nodes(tmp_path):
    """No module of dbc, plant_emulator, controller or bench/orchestration imports the RL stack,
    and `bench simulate --controller ddpg:ACTOR.json` runs without torch loaded."""
    heavy = {"torch", "stable_baselines3", "gymnasium"}
    for folder in ("dbc", "plant_emulator", "controller", "bench/orchestration"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                         [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                assert not {n.split(".")[0] for n in names} & heavy, path
    actor = random_actor(tmp_path / "actor.json")
    code = ("import sys; from bench.cli import main; "
            f"rc = main(['simulate', '--wind', 'step:8', '--controller', 'ddpg:{actor}', "
            "'--duration', '2', '--json']); "
            "assert rc == 0 and 'torch' not in sys.modules, sorted(m for m in sys.modules "
            "if m.startswith('torch'))[:3]")
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert json.loads(run.stdout)["controller"] == "ddpg"


@pytest.mark.parametrize("content,needle", [
    ("{not json", "not JSON"),
    (json.dumps({"policy": "rbf-paper", "theta": [1.0] * 12, "version": 0}), "not an actor"),
    ("first layer of 5 inputs", "layer 1 weight has shape 16x5, expected nx6"),
    ("output of 2 values", "layer 2 weight has shape 2x16, expected 1x16"),
    ("ragged", "ragged"),
    ("bias too short", "layer 1 bias has shape 15, expected 16"),
    ("nan weight", "not a finite number"),
    ("cut_full below cut_in", "'cut_full_rad_s' must be a number from cut_in_rad_s (5)"),
])
def test_an_actor_file_that_is_not_one_is_one_line_exit_2(tmp_path, cli, content, needle):
    path = tmp_path / "actor.json"
    if content.startswith("{"):
        path.write_text(content)
    else:
        doc = json.loads(random_actor(path, n_in=5 if "5 inputs" in content else 6).read_text())
        w1, w2 = doc["layers"][0], doc["layers"][1]
        if "output" in content:
            w2["weight"] = w2["weight"] * 2
        elif "ragged" in content:
            w1["weight"][3] = w1["weight"][3][:4]
        elif "bias" in content:
            w1["bias"] = w1["bias"][:15]
        elif "nan" in content:
            w1["weight"][0][0] = float("nan")
        elif "cut_full" in content:
            doc.update(cut_in_rad_s=5.0, cut_full_rad_s=4.0)
        path.write_text(json.dumps(doc))
    status, out, err = cli("simulate", "--wind", "step:8", "--controller", f"ddpg:{path}",
                           "--duration", "1")
    lines = err.strip().splitlines()
    assert status == 2 and out == "" and len(lines) == 1, err
    assert "actor file" in lines[0] and needle in lines[0], lines[0]


@pytest.mark.parametrize("argv,needle", [
    (["--algo", "td3"], "invalid choice: 'td3'"),
    (["--algo", "ddpg", "--stage", "1"], "--stage is an option of --algo rlmcmc"),
    (["--algo", "ddpg", "--episodes", "0"], "--episodes"),
    (["--episodes", "3"], "--episodes is an option of --algo ddpg"),
    (["--cut-full", "9"], "--cut-full is an option of --algo ddpg"),
    (["--algo", "ddpg", "--cut-in", "8", "--cut-full", "6"], "--cut-full must be within the cut-in (8)"),
    (["--algo", "ddpg", "--out", "{file}"], "exists and is not a directory"),
])
def test_bad_train_input_is_one_line_exit_2(tmp_path, cli, argv, needle):
    (tmp_path / "file.txt").write_text("x")
    status, out, err = cli("train", *[a.format(file=tmp_path / "file.txt") for a in argv])
    lines = err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and needle in lines[0], err


def test_the_shipped_actor_loads_with_its_provenance():
    if not SHIPPED_ACTOR.exists():
        pytest.skip("no actor shipped (bench train --algo ddpg --ship)")
    layers, doc = load_actor(SHIPPED_ACTOR)
    assert doc["command"].startswith("bench train --algo ddpg") and "seed" in doc
    assert doc["episodes"] == 300 and doc["env_steps"] > 0 and doc["wall_s"] > 0
    assert " /" not in doc["command"] and '"/' not in SHIPPED_ACTOR.read_text()  # relative only


def test_the_shipped_actor_beats_mppt1_on_every_dryden_seed():
    """The acceptance of docs/ddpg.md: efficiency_elec above mppt1's on each of the paper's ten
    Dryden seeds (600 s, sensor-noise seed 1, from 1 rad/s: bench reproduce's cases)."""
    if not SHIPPED_ACTOR.exists():
        pytest.skip("no actor shipped (bench train --algo ddpg --ship)")
    margins = {s: run_case(Case(f"dryden:seed={s}", 600.0, "ddpg", 1))["efficiency_elec"]
               - run_case(Case(f"dryden:seed={s}", 600.0, "mppt1", 1))["efficiency_elec"]
               for s in range(1, 11)}
    assert min(margins.values()) > 0.0, margins


def test_a_validation_run_the_simulator_refuses_scores_zero(monkeypatch):
    """A checkpoint whose validation run fails the energy-balance check (a campaign ended on
    one at episode 230) loses the selection instead of ending the training."""
    from learner.ddpg import ddpg
    from plant_emulator.plant import NumericalFailure

    class Failing(ddpg.Scenario):
        def run(self, controller, record=False):
            if controller != "mppt1":
                raise NumericalFailure("numerical failure: the energy balance misses")
            return super().run(controller, record)

    monkeypatch.setattr(ddpg, "Scenario", Failing)
    layers = [(np.zeros((4, 6)), np.zeros(4)), (np.zeros((1, 4)), np.zeros(1))]
    score, effs = ddpg.validation_score(layers, 5.0, winds=("dryden:seed=1500",), seconds=10.0)
    mppt1 = run_case(Case("dryden:seed=1500", 10.0, "mppt1", 101))["efficiency_elec"]
    assert effs == [0.0] and score == -mppt1 < 0.0
