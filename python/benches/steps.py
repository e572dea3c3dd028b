"""Env steps per second from Python: `rfsr.Env` (one `step` call per step) and
`rfsr.VecEnv` at 1 / 16 / 64 environments (one call per batch), random actions
drawn beforehand, on the config given (default: the paper's). Prints a table
and, last, one JSON line. Each figure is the best of `--repeats` runs of
`--seconds` each (the host is shared and noisy).

    python python/benches/steps.py [--config paper] [--seconds 3] [--repeats 3] [--threads 1 2]
"""

import argparse
import json
import time

import numpy as np

import rfsr


def rate(step, actions, seconds: float, per_call: int) -> float:
    """Env steps/s of calling `step` with the pre-drawn `actions` in turn."""
    n = len(actions)
    calls, k = 0, 0
    t0 = time.perf_counter()
    deadline = t0 + seconds
    while True:
        for _ in range(64):
            step(actions[k])
            k = (k + 1) % n
        calls += 64
        if time.perf_counter() >= deadline:
            break
    return calls * per_call / (time.perf_counter() - t0)


def bench_env(config: str, seconds: float) -> float:
    env = rfsr.Env(config, seed=0)
    env.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, size=(4096, 9)).astype(np.float32)

    def step(a):
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()

    return rate(step, actions, seconds, 1)


def bench_vec(config: str, num_envs: int, threads: int, seconds: float) -> float:
    vec = rfsr.VecEnv(config, num_envs, seed=0, threads=threads)
    vec.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, size=(256, num_envs, 9)).astype(np.float32)
    return rate(vec.step, actions, seconds, num_envs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="paper")
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = p.parse_args()
    best = lambda f: max(f() for _ in range(args.repeats))  # noqa: E731
    results = {"config": args.config, "Env": best(lambda: bench_env(args.config, args.seconds))}
    print(f"{'Env (one step a call)':<28} {results['Env']:>12,.0f} env steps/s")
    for threads in args.threads:
        for n in (1, 16, 64):
            r = best(lambda: bench_vec(args.config, n, threads, args.seconds))
            results[f"VecEnv {n} envs, {threads} thread(s)"] = r
            print(f"{f'VecEnv {n:>2} envs, {threads} thread(s)':<28} {r:>12,.0f} env steps/s")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
