"""What rfsr hands to other tools, read back by those tools: the ONNX policy
in onnxruntime against `learner eval`'s actions, and the TensorBoard event
files through TensorBoard's own reader against `metrics.jsonl`."""

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime
import pytest

import rfsr
from test_rfsr import REPO, cargo_run

# float32 end to end, where rfsr normalizes in float64 and takes tanh through
# exp: 1e-5 on actions in [-1, 1] is the bound.
ONNX_TOL = 1e-5


def onnx_actions(path: Path, obs: np.ndarray) -> np.ndarray:
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (action,) = session.run(["action"], {"obs": np.ascontiguousarray(obs, dtype=np.float32)})
    return action


def random_observations(policy_json: Path, n: int, seed: int) -> np.ndarray:
    """Observations around the policy's normalizer statistics, out to 4
    standard deviations and some beyond its clip (to reach every branch)."""
    c = json.loads(policy_json.read_text())
    mean = np.array(c["obs_mean"])
    std = np.sqrt(np.array(c["obs_var"]) + 1e-8)
    rng = np.random.default_rng(seed)
    scale = np.where(rng.random((n, 1)) < 0.1, 15.0, 4.0)
    return (mean + std * scale * rng.standard_normal((n, mean.size))).astype(np.float32)


def test_onnx_export_gives_learner_evals_actions(tmp_path):
    policy = REPO / "assets" / "policies" / "paper.json"
    config = REPO / "configs" / "paper.toml"
    onnx_path = tmp_path / "paper.onnx"
    cargo_run(
        "learner", "export", "--format", "onnx", "--checkpoint", str(policy),
        "--config", str(config), "--out", str(onnx_path),
    )
    # learner eval's episode, its observations replayed through the env.
    out = tmp_path / "eval"
    cargo_run(
        "learner", "eval", "--checkpoint", str(policy), "--config", str(config),
        "--episodes", "1", "--out", str(out),
    )
    header = (out / "episode_0.csv").read_text().splitlines()[0].split(",")
    rows = np.loadtxt(out / "episode_0.csv", delimiter=",", skiprows=1, ndmin=2)
    a0 = header.index("a0")
    eval_actions = rows[:, a0 : a0 + 9].astype(np.float32)
    env = rfsr.Env("paper", seed=0)
    obs, _ = env.reset()
    observations = []
    for a in eval_actions:
        observations.append(obs)
        obs, *_ = env.step(a)
    got = onnx_actions(onnx_path, np.stack(observations))
    assert got.shape == eval_actions.shape
    assert np.max(np.abs(got - eval_actions)) <= ONNX_TOL
    # 1000 observations off the episode.
    obs = random_observations(policy, 1000, seed=1)
    want = rfsr.Policy.load(policy)(obs)
    assert np.max(np.abs(onnx_actions(onnx_path, obs) - want)) <= ONNX_TOL
    # The model states its opset and layout.
    import onnx

    model = onnx.load(str(onnx_path))
    onnx.checker.check_model(model, full_check=True)
    assert [o.version for o in model.opset_import] == [17]
    meta = {p.key: p.value for p in model.metadata_props}
    names = json.loads(meta["rfsr.observation"])
    assert len(names) == 20 and names[:2] == ["base_qx", "base_qy"]
    assert json.loads(meta["rfsr.action"])[0] == "wheel/rw_x_joint"


@pytest.mark.parametrize("name", rfsr.policies())
def test_every_shipped_policy_exports(tmp_path, name):
    policy = rfsr.Policy.load(name)
    path = tmp_path / f"{name}.onnx"
    policy.to_onnx(path)
    env = rfsr.Env(name, seed=3)
    obs, _ = env.reset()
    rows = []
    for _ in range(200):
        rows.append(obs)
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        if terminated or truncated:
            obs, _ = env.reset()
    obs = np.concatenate([np.stack(rows), random_observations(REPO / "assets" / "policies" / f"{name}.json", 300, 2)])
    got = onnx_actions(path, obs)
    assert got.shape == (len(obs), policy.action_dim)
    assert np.max(np.abs(got - policy(obs))) <= ONNX_TOL


def test_onnx_export_refuses_bad_input(tmp_path):
    with pytest.raises(ValueError, match=r"takes 20 observation entries, but shielded describes 36"):
        rfsr.Policy.load("paper").to_onnx(tmp_path / "x.onnx", config="shielded")
    with pytest.raises(ValueError, match=r"needs the config the policy was trained with"):
        rfsr.Policy.load(REPO / "assets" / "policies" / "paper.json").to_onnx(tmp_path / "x.onnx")
    with pytest.raises(ValueError, match=r"unable to write the ONNX model .*no-such-folder"):
        rfsr.Policy.load("paper").to_onnx(tmp_path / "no-such-folder" / "x.onnx")


def test_tensorboard_events_equal_the_metrics(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    config = tmp_path / "tb.toml"
    config.write_text(
        f'extends = "{REPO / "configs" / "paper.toml"}"\n'
        "[ppo]\nenvs = 4\nn_steps = 64\nminibatch = 64\nepochs = 2\neval_every = 2\n"
    )
    run = tmp_path / "run"
    cargo_run(
        "learner", "train", "--config", str(config), "--steps", "1024",
        "--single-process", "--run-dir", str(run),
    )
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(records) == 4
    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"charts/steps_per_s", "losses/value_loss", "losses/explained_variance", "eval/success_rate"} <= tags
    logged = 0
    for key in records[0]:
        tag = key if "/" in key else ("losses/" + key if key == "explained_variance" else "charts/" + key)
        want = [(r["env_steps"], r[key]) for r in records if r[key] is not None]
        got = [(e.step, e.value) for e in acc.Scalars(tag)] if want else []
        # TensorBoard's scalars are float32 (as PyTorch's SummaryWriter writes).
        assert got == [(s, float(np.float32(v))) for s, v in want], key
        logged += len(got)
    assert logged > 4 * 20
    # Off by the config key: no event file.
    config.write_text(config.read_text() + "tensorboard = false\n")
    quiet = tmp_path / "quiet"
    cargo_run(
        "learner", "train", "--config", str(config), "--steps", "256",
        "--single-process", "--run-dir", str(quiet),
    )
    assert (quiet / "metrics.jsonl").exists()
    assert not list(quiet.glob("*tfevents*"))


def rrd_columns(path: Path) -> dict[str, dict[str, dict[int, Any]]]:
    """A recording read back with rerun's own reader: entity -> column ->
    step -> value (a one-instance row as that instance; static rows under
    step -1)."""
    import rerun as rr

    out: dict[str, dict[str, dict[int, Any]]] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        cols = batch.schema.names
        steps = batch.column("step").to_numpy().tolist() if "step" in cols else [-1] * batch.num_rows
        entity = out.setdefault(chunk.entity_path, {})
        for c in cols:
            if ":" not in c or c.startswith("rerun."):
                continue
            values = batch.column(c).to_pylist()
            one = [v[0] if isinstance(v, list) and len(v) == 1 else v for v in values]
            entity.setdefault(c, {}).update({s: v for s, v in zip(steps, one) if v is not None})
    return out


def test_replay_records_the_episodes_poses_and_errors(tmp_path):
    from rfsr import replay

    out = tmp_path / "tumbling.rrd"
    (summary,) = replay.record(rfsr.Policy.load("tumbling"), "tumbling", out, seed=5)
    # The same episode again, read off the environment step by step.
    env = rfsr.Env("tumbling", seed=5)
    policy = rfsr.Policy.load("tumbling")
    obs, _ = env.reset()
    links, tools, targets, errors, actions = [], [], [], [], []
    done = False
    while not done:
        links.append(env._env.link_poses())
        tools.append(env._env.tool_pose())
        targets.append(env._env.target_pose())
        a = policy(obs)
        actions.append(a)
        obs, _, terminated, truncated, info = env.step(a)
        errors.append((info["e_p"], info["e_ee"], info["e_b"]))
        done = terminated or truncated
    links.append(env._env.link_poses())
    tools.append(env._env.tool_pose())
    targets.append(env._env.target_pose())
    steps = len(errors)
    assert summary["steps"] == steps and summary["success"] == info["is_success"]
    cols = rrd_columns(out)
    names = env._env.link_names()
    # Poses are stored as float32: equal to the episode's within 1e-6 m.
    for k in (0, steps // 2, steps):
        for i, name in enumerate(names):
            t = cols[f"/world/links/{name}"]
            np.testing.assert_allclose(t["Transform3D:translation"][k], links[k][i, :3], atol=1e-6)
            np.testing.assert_allclose(t["Transform3D:quaternion"][k], links[k][i, 3:], atol=1e-6)
        np.testing.assert_allclose(cols["/world/tool"]["Transform3D:translation"][k], tools[k][:3], atol=1e-6)
        np.testing.assert_allclose(cols["/world/target"]["Transform3D:translation"][k], targets[k][:3], atol=1e-6)
    assert len(cols["/world/links/satellite"]["Transform3D:translation"]) == steps + 1
    # Errors and commands are float64 series: equal.
    for j, name in enumerate(["position", "orientation", "base_attitude"]):
        series = cols[f"/errors/{name}"]["Scalars:scalars"]
        assert [series[k + 1] for k in range(steps)] == [e[j] for e in errors], name
    a0 = cols["/commands/a0"]["Scalars:scalars"]
    assert [a0[k] for k in range(steps)] == [float(a[0]) for a in actions]
    # The satellite's box and the wheels' discs, from the URDF.
    box = cols["/world/links/satellite/visual_0"]["Boxes3D:half_sizes"][-1]
    np.testing.assert_allclose(box, [0.3, 0.3, 0.25])
    assert "Cylinders3D:radii" in cols["/world/links/rw_x_link/visual_0"]
    assert "Points3D:positions" in cols["/world/client"]


def test_replay_command_line_and_its_errors(tmp_path, monkeypatch, capsys):
    from rfsr import replay

    out = tmp_path / "paper.rrd"
    assert replay.main(["--policy", "paper", "--config", "paper", "--out", str(out), "--episodes", "2"]) == 0
    assert "episode 1:" in capsys.readouterr().out
    assert "/episode_1/world/links/satellite" in rrd_columns(out)
    assert replay.main(["--policy", "paper", "--config", "paper", "--out", str(tmp_path / "no" / "x.rrd")]) == 2
    assert "no folder" in capsys.readouterr().err
    monkeypatch.setitem(__import__("sys").modules, "rerun", None)
    assert replay.main(["--policy", "paper", "--config", "paper", "--out", str(out)]) == 2
    assert 'pip install "rfsr[replay]"' in capsys.readouterr().err


def test_video_example_writes_the_episode(tmp_path):
    import importlib.util

    from moviepy import VideoFileClip

    spec = importlib.util.spec_from_file_location("record_video", REPO / "python" / "examples" / "record_video.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    r = example.record("paper", "paper", tmp_path / "videos", seed=0, fps=60)
    assert r["success"]
    (video,) = (tmp_path / "videos").glob("*.mp4")
    clip = VideoFileClip(str(video))
    frames = list(clip.iter_frames())
    # One frame per step and the reset's; H.264 is lossy, so the first frame
    # is compared with the drawing of the start on average.
    assert abs(len(frames) - (r["steps"] + 1)) <= 1
    assert frames[0].shape == (480, 560, 3)
    env = rfsr.Env("paper", seed=0, render_mode="rgb_array")
    env.reset(seed=0)
    start = env.render().astype(float)
    assert np.mean(np.abs(frames[0].astype(float) - start)) < 8.0
    clip.close()


def test_replay_draws_the_client_body(tmp_path):
    """With a client body (configs/client.toml), the replay draws its bus
    and panels in the client's frame and moves that frame as the episode's
    environment does."""
    from rfsr import replay

    out = tmp_path / "client.rrd"
    replay.record(rfsr.Policy.load("tumbling"), "client", out, seed=5)
    env = rfsr.Env("client", seed=5)
    policy = rfsr.Policy.load("tumbling")
    obs, _ = env.reset()
    frames = [env._env.client_frame()]
    for _ in range(20):
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        frames.append(env._env.client_frame())
        assert not (terminated or truncated)
    cols = rrd_columns(out)
    body = cols["/world/client_body"]["Transform3D:translation"]
    for k in (0, 10, 20):
        np.testing.assert_allclose(body[k], frames[k][:3], atol=1e-6)
    halves = cols["/world/client_body/shape"]["Boxes3D:half_sizes"][-1]
    np.testing.assert_allclose(halves[0], [0.5, 0.5, 0.5])
    assert len(halves) == 3, "the bus and two panels"
    assert not np.allclose(body[0], body[20]), "the client drifts and tumbles"


def test_replay_logs_the_grasp_and_its_events():
    """The capture's series and events as the replay writes them, through a
    recorder that keeps what it is given."""
    import rerun as rr

    from rfsr import replay

    class Keep:
        def __init__(self):
            self.logged = []

        def log(self, path, item):
            self.logged.append((path, item))

    rec = Keep()
    info = {"grasp_held": True, "stack_rate": math.radians(2.0), "wheel_margin": 0.5, "grasp_failure": None}
    replay._log_grasp(rr, rec, "", info, 7, False)
    paths = [p for p, _ in rec.logged]
    assert paths == ["grasp/held", "grasp/stack_rate", "grasp/wheel_margin", "grasp/events"]
    # Held before: no event; a failure is one.
    rec.logged.clear()
    replay._log_grasp(rr, rec, "episode_1/", {**info, "grasp_failure": "effort_limit"}, 9, True)
    assert [p for p, _ in rec.logged][-1] == "episode_1/grasp/events"
    assert len(rec.logged) == 4
