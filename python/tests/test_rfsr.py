"""The Python package against rfsr's own tools: Gymnasium's checker on every
registered id, `sim-worker replay` and `learner eval` bit for bit, VecEnv
against single Envs, the shipped paper policy reaching its goal, and bad input
raising the Rust message. Run from the repository (the cargo commands find the
workspace from here); `.ci/run` runs it after the cargo tests."""

import json
import os
import subprocess
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rfsr

REPO = Path(__file__).resolve().parents[2]
IDS = [
    "rfsr/Paper-v0",
    "rfsr/Robust-v0",
    "rfsr/Precision-v0",
    "rfsr/Shielded-v0",
    "rfsr/PrecisionWide-v0",
    "rfsr/ShieldedHold-v0",
    "rfsr/Panda-v0",
    "rfsr/Tumbling-v0",
    "rfsr/Capture-v0",
    "rfsr/Uncertain-v0",
    "rfsr/TumblingClient-v0",
    "rfsr/CaptureClient-v0",
    "rfsr/PandaContact-v0",
    "rfsr/Mission-v0",
]


def cargo_run(package: str, *args: str) -> str:
    """Runs one of the workspace's binaries: the one `cargo test` built, in
    `$RFSR_BIN_DIR` (scripts/test sets it), else through `cargo run`."""
    bin_dir = os.environ.get("RFSR_BIN_DIR")
    command = [str(Path(bin_dir) / package)] if bin_dir else ["cargo", "run", "-q", "-p", package, "--"]
    out = subprocess.run([*command, *args], cwd=REPO, check=True, capture_output=True, text=True)
    return out.stdout


def fixed_actions(steps: int, seed: int, width: int = 9) -> np.ndarray:
    """Smooth actions that move every joint, some past the [-1, 1] clip."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps)[:, None] / 240.0
    phase = rng.uniform(0, 2 * np.pi, size=width)
    freq = rng.uniform(0.5, 2.0, size=width)
    return (1.2 * np.sin(2 * np.pi * freq * t + phase)).astype(np.float32)


def short_config(tmp_path: Path, base: str, max_steps: int) -> Path:
    """A config of the repository's `base` with short episodes."""
    path = tmp_path / f"{base}-short.toml"
    path.write_text(
        f'extends = "{REPO / "configs" / (base + ".toml")}"\n[task]\nmax_steps = {max_steps}\n'
    )
    return path


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 560, 3) and frame.dtype == np.uint8
    assert (frame < 128).any(), "something is drawn"


@pytest.mark.parametrize("config,seed,width", [("paper", 0, 9), ("robust", 11, 9), ("panda", 5, 11), ("uncertain", 3, 9)])
def test_fixed_actions_match_sim_worker_replay(tmp_path, config, seed, width):
    actions = fixed_actions(400, seed=3, width=width)
    path = tmp_path / "actions.jsonl"
    path.write_text("".join(json.dumps({"action": [float(x) for x in a]}) + "\n" for a in actions))
    lines = cargo_run(
        "sim-worker",
        "replay",
        "--config",
        str(REPO / "configs" / f"{config}.toml"),
        "--actions",
        str(path),
        "--seed",
        str(seed),
    ).splitlines()
    want = [json.loads(line) for line in lines]
    assert len(want) > 20
    env = rfsr.Env(config, seed=seed)
    assert env.action_space.shape == (width,)
    env.reset()
    for a, w in zip(actions, want):
        obs, reward, terminated, truncated, info = env.step(a)
        assert obs.dtype == np.float32
        np.testing.assert_array_equal(obs, np.asarray(w["obs"], dtype=np.float32))
        assert reward == w["reward"]
        assert (terminated, truncated, info["is_success"]) == (w["terminated"], w["truncated"], w["success"])
        assert (info["e_p"], info["e_ee"], info["e_b"]) == (w["e_p"], w["e_ee"], w["e_b"])
    q, _ = env.state()
    np.testing.assert_array_equal(q, np.asarray(want[-1]["q"]))
    # reset(seed=) starts the same episode again.
    env.reset(seed=seed)
    obs, reward, *_ = env.step(actions[0])
    np.testing.assert_array_equal(obs, np.asarray(want[0]["obs"], dtype=np.float32))


@pytest.mark.parametrize("threads", [1, 3])
def test_vecenv_equals_single_envs(tmp_path, threads):
    # The shielded config: the wide starts with the safety layer acting.
    config = short_config(tmp_path, "shielded", max_steps=60)
    n, seed = 5, 40
    vec = rfsr.VecEnv(config, n, seed=seed, threads=threads)
    assert vec.threads == threads
    envs = [rfsr.Env(config, seed=seed + i) for i in range(n)]
    obs, _ = vec.reset(seed=seed)
    singles = [e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]
    np.testing.assert_array_equal(obs, np.stack(singles))
    rng = np.random.default_rng(1)
    ended = shielded = 0
    for _ in range(150):
        actions = rng.uniform(-1, 1, size=(n, 9)).astype(np.float32)
        obs, rewards, term, trunc, info = vec.step(actions)
        assert rewards.dtype == np.float64
        for i, e in enumerate(envs):
            o, r, te, tr, inf = e.step(actions[i])
            assert (rewards[i], term[i], trunc[i]) == (r, te, tr)
            assert (info["e_p"][i], info["e_b"][i], info["is_success"][i]) == (inf["e_p"], inf["e_b"], inf["is_success"])
            assert info["shield"][i] == inf["shield"]
            shielded += inf["shield"] > 0
            if te or tr:
                ended += 1
                assert info["_final_obs"][i]
                np.testing.assert_array_equal(info["final_obs"][i], o)
                assert info["final_info"]["e_p"][i] == inf["e_p"]
                o, _ = e.reset()
            np.testing.assert_array_equal(obs[i], o)
    assert ended >= n, "episodes ended and were reset"
    assert shielded > 0, "the safety layer acted"


def test_shield_holds_the_base_and_reports_its_change():
    """A full-rate arm swing: without the layer the base runs into the robust
    config's 0.13 rad limit, with it the base stays within 0.122 rad
    (tests/shield.rs, from Python), and ``info["shield"]`` says when it acted
    (never without it)."""
    worst = {}
    for name in ["robust", "shielded"]:
        env = rfsr.Env(name, seed=3)
        env.reset()
        w, changes = 0.0, []
        for k in range(600):
            a = np.zeros(9, np.float32)
            a[3:] = 1.0 if (k // 150) % 2 == 0 else -1.0
            _, _, terminated, truncated, info = env.step(a)
            w = max(w, info["e_b"])
            changes.append(info["shield"])
            if terminated or truncated:
                break
        worst[name] = (w, max(changes))
    assert worst["robust"][0] > 0.125 and worst["robust"][1] == 0.0, worst
    assert worst["shielded"][0] <= 0.122 and worst["shielded"][1] > 0.0, worst


def test_vecenv_make_vec():
    vec = gymnasium.make_vec("rfsr/Paper-v0", num_envs=3, vectorization_mode="vector_entry_point")
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (3, 20) and vec.single_action_space.shape == (9,)
    obs, rewards, term, trunc, info = vec.step(np.zeros((3, 9), np.float32))
    # The paper's start is fixed: the same for every seed.
    np.testing.assert_array_equal(obs[0], obs[2])


def test_paper_policy_reaches_the_goal_as_learner_eval(tmp_path):
    policy = rfsr.Policy.load(REPO / "assets" / "policies" / "paper.json")
    shipped = rfsr.Policy.load("paper")
    env = rfsr.Env("paper", seed=0)
    obs, _ = env.reset()
    actions = []
    for _ in range(env._env.max_steps):
        a = policy(obs)
        np.testing.assert_array_equal(a, shipped(obs))
        actions.append(a)
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            break
    assert info["is_success"], info
    assert info["e_p"] < 0.15 and info["e_b"] < 0.15
    out = tmp_path / "eval"
    summary = json.loads(
        cargo_run(
            "learner",
            "eval",
            "--checkpoint",
            str(REPO / "assets" / "policies" / "paper.json"),
            "--config",
            str(REPO / "configs" / "paper.toml"),
            "--episodes",
            "1",
            "--out",
            str(out),
        ).splitlines()[-1]
    )
    assert summary["success_rate"] == 1.0
    rows = np.loadtxt(out / "episode_0.csv", delimiter=",", skiprows=1, ndmin=2)
    header = (out / "episode_0.csv").read_text().splitlines()[0].split(",")
    a0 = header.index("a0")
    np.testing.assert_array_equal(np.stack(actions), rows[:, a0 : a0 + 9].astype(np.float32))
    # A batch of observations gives each row's action.
    batch = np.stack([env.reset(seed=s)[0] for s in range(3)])
    np.testing.assert_array_equal(policy(batch)[1], policy(batch[1]))
    sampled = policy(batch, deterministic=False, rng=np.random.default_rng(0))
    assert sampled.shape == (3, 9) and np.all(np.abs(sampled) <= 1)
    assert not np.array_equal(sampled, policy(batch))


def test_bad_input_raises_the_rust_message(tmp_path):
    env = rfsr.Env("paper", seed=0)
    env.reset()
    with pytest.raises(ValueError, match=r"shape \[8\], expected \(9,\)"):
        env.step(np.zeros(8))
    with pytest.raises(ValueError, match=r"action\[2\] = NaN is not finite"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0, 0, 0, 0]))
    vec = rfsr.VecEnv("paper", 2, seed=0)
    with pytest.raises(ValueError, match=r"expected \(2, 9\)"):
        vec.step(np.zeros((3, 9)))
    with pytest.raises(ValueError, match=r"action\[10\] = inf is not finite"):
        vec.step(np.array([[0] * 9, [0, np.inf] + [0] * 7]))
    bad = tmp_path / "bad.toml"
    bad.write_text('[task]\nmax_steps = 100\nbogus_key = 1\n')
    with pytest.raises(ValueError, match=r"(?s)bad\.toml.*line 3.*unknown field `bogus_key`"):
        rfsr.Env(bad)
    with pytest.raises(ValueError, match=r"no shipped config 'papr'"):
        rfsr.Env("papr")
    with pytest.raises(ValueError, match=r"out of range"):
        (tmp_path / "range.toml").write_text("[physics]\ndt = -1.0\n")
        rfsr.Env(tmp_path / "range.toml")
    with pytest.raises(ValueError, match=r"unable to read the checkpoint .*missing\.json"):
        rfsr.Policy.load(tmp_path / "missing.json")
    with pytest.raises(ValueError, match=r"observations have shape \[7\]"):
        rfsr.Policy.load("paper")(np.zeros(7))
    with pytest.raises(ValueError, match="no reset options"):
        env.reset(options={"start": 1})


def test_contact_reaches_info_in_env_and_vecenv(tmp_path):
    """With ``contact.check``, a full-rate arm swing from the robust starts
    drives the arm into something: ``info`` says how deep and which pair,
    VecEnv's arrays equal the single environments', and without the check
    ``info`` has no contact keys."""
    path = tmp_path / "contact.toml"
    path.write_text(
        f'extends = "{REPO / "configs" / "robust.toml"}"\n'
        '[contact]\ncheck = true\non_contact = "continue"\n'
        "[task]\nbase_limit = inf\nmax_steps = 5000\n"
    )
    swing = np.zeros((400, 9), np.float32)
    swing[:, 3:] = 1.0
    single = []
    for i in range(2):
        env = rfsr.Env(path, seed=10 + i)
        env.reset()
        rows = []
        for a in swing:
            _, _, terminated, truncated, info = env.step(a)
            rows.append((info["contact_depth"], info["d_arm_base"], info["d_arm_self"], info["d_client"]))
            if info["contact_depth"] > 0:
                assert len(info["contact_pair"]) == 2, info
            else:
                assert info["contact_pair"] is None
            assert not (terminated or truncated)
        single.append(np.array(rows))
    assert max(s[:, 0].max() for s in single) > 0.0, "the swing must reach a contact"
    assert np.isinf(single[0][:, 3]).all(), "no client, no client pairs"
    vec = rfsr.VecEnv(path, 2, seed=10)
    vec.reset()
    batched = []
    for a in swing:
        _, _, _, _, infos = vec.step(np.stack([a, a]))
        batched.append(np.stack([infos["contact_depth"], infos["d_arm_base"], infos["d_arm_self"], infos["d_client"]], axis=1))
    batched = np.array(batched)
    for i in range(2):
        np.testing.assert_array_equal(batched[:, i, :], single[i])
    _, _, _, _, info = rfsr.Env("robust", seed=1).step(swing[0])
    assert "contact_depth" not in info


def test_mission_info_carries_the_grasp():
    env = rfsr.Env("mission", seed=1)
    env.reset()
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert info["grasp_held"] is False and info["grasp_failure"] is None
    assert 0.0 < info["wheel_margin"] <= 1.0
    plain = rfsr.Env("tumbling", seed=1)
    plain.reset()
    assert "grasp_held" not in plain.step(np.zeros(9, dtype=np.float32))[4]
