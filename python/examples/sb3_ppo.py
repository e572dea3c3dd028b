"""stable-baselines3's PPO on rfsr/Paper-v0, with the paper's hyperparameters
(configs/paper.toml [ppo]: 8 environments x 512 steps, 10 epochs of minibatch
64, clip 0.2, lr 3e-4 falling linearly, target KL 0.075, a 128-64-64 tanh
network with separate actor and critic, observations normalized like rfsr's
learner), then the trained policy evaluated on the paper's start.

Not run by CI (torch is heavy): `pip install stable-baselines3` beside rfsr, then

    python python/examples/sb3_ppo.py [--steps 1000000] [--seed 0] [--out runs/sb3]
"""

import argparse
import time

import gymnasium
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import rfsr  # noqa: F401  (registers rfsr/Paper-v0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/sb3")
    args = p.parse_args()
    torch.set_num_threads(1)
    env = VecNormalize(
        make_vec_env("rfsr/Paper-v0", n_envs=8, seed=args.seed), norm_obs=True, norm_reward=False, clip_obs=10.0
    )
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=512,
        batch_size=64,
        n_epochs=10,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        learning_rate=lambda remaining: 3e-4 * remaining,
        target_kl=0.075,
        policy_kwargs=dict(net_arch=dict(pi=[128, 64, 64], vf=[128, 64, 64]), activation_fn=torch.nn.Tanh),
        seed=args.seed,
        verbose=1,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    wall = time.perf_counter() - t0
    model.save(f"{args.out}/ppo_paper")
    env.save(f"{args.out}/vecnormalize.pkl")
    env.training = False

    # The paper's start (fixed), the deterministic policy.
    single = gymnasium.make("rfsr/Paper-v0")
    obs, _ = single.reset(seed=0)
    for step in range(1, 5001):
        action, _ = model.predict(env.normalize_obs(obs[None]), deterministic=True)
        obs, _, terminated, truncated, info = single.step(action[0])
        if terminated or truncated:
            break
    print(
        f"{args.steps} env steps in {wall:.0f} s ({args.steps / wall:,.0f} env steps/s); "
        f"paper start: success {info['is_success']} after {step} steps, "
        f"e_p {info['e_p']:.4f} m, e_b {info['e_b']:.4f} rad"
    )


if __name__ == "__main__":
    main()
