"""Times Hopper-v4 and Walker2d-v4 under gymnasium and MuJoCo's Python bindings, the peer of
`cargo bench --features mujoco --bench locomotion`, with the same two scenarios:

- raw: from the reset state with zero controls, 100 000 `mujoco.mj_step` calls on the env's own
  model and data;
- env: 20 000 `env.step` calls of `gymnasium.make(...)` (its default wrappers included) with
  actions uniform in [-1, 1) drawn beforehand, resetting whenever an episode terminates or is
  truncated.

Median of five runs, one thread. Exits 0 with a message when gymnasium or mujoco is missing.
"""
import os
import platform
import statistics
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
try:
    import gymnasium as gym
    import mujoco
    import numpy as np
except ImportError:
    print("gymnasium and mujoco not installed: pip install gymnasium mujoco==3.17.0; skipping")
    sys.exit(0)

RAW_STEPS = 100_000
ENV_STEPS = 20_000
RUNS = 5


def median_time(f):
    times = []
    for _ in range(RUNS):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main():
    print(f"machine: {platform.processor() or platform.machine()}; gymnasium {gym.__version__}, "
          f"mujoco {mujoco.__version__}, numpy {np.__version__}")
    for name in ["Hopper-v4", "Walker2d-v4"]:
        env = gym.make(name)
        inner = env.unwrapped
        m, d = inner.model, inner.data

        def raw():
            env.reset(seed=0)
            d.ctrl[:] = 0.0
            for _ in range(RAW_STEPS):
                mujoco.mj_step(m, d)

        rng = np.random.default_rng(0)
        actions = rng.uniform(-1.0, 1.0, size=(ENV_STEPS, m.nu)).astype(np.float32)

        def full():
            seed = 0
            env.reset(seed=seed)
            for a in actions:
                _, _, terminated, truncated, _ = env.step(a)
                if terminated or truncated:
                    seed += 1
                    env.reset(seed=seed)

        t_raw = median_time(raw)
        t_env = median_time(full)
        print(f"{name}: raw mj_step {RAW_STEPS / t_raw / 1e3:.1f} k steps/s "
              f"({t_raw / RAW_STEPS * 1e6:.2f} us); env step {ENV_STEPS / t_env / 1e3:.1f} k steps/s "
              f"({t_env / ENV_STEPS * 1e6:.1f} us)")


if __name__ == "__main__":
    main()
