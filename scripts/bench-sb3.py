"""Stable-Baselines3's five algorithms at this project's shapes, env steps/s on one core: the
"same algorithm in SB3" of issue 15's speed goal, beside `trainer bench --only algorithms`.

Not the project's environment, which is Rust and has no Python binding: a stand-in of its
shapes (8 inputs, one action in [-1, 1], 48 steps a day, the paper's observation) whose step
costs SB3 a few microseconds of Python against milliseconds of update, so SB3's figure is, if
anything, flattering. The settings are the trainer's defaults for each algorithm
(`crates/bess-core/src/policy.rs`'s `SacConfig`, `trainer/src/td3.rs`, `trainer/src/ppo.rs`):
2 x 64 ReLU networks, learning rate 5e-4; off-policy a buffer of 10,000, 500 warm-up steps,
batch 256, one gradient step per env step, exploration noise 0.1 (TD3, DDPG); PPO 8
environments of 256 steps, 10 epochs of minibatches of 64; A2C 8 environments of 5 steps,
Adam and normalised advantages (the trainer's two changes to SB3's A2C). One torch thread.

Usage (SB3, torch and gymnasium from PyPI): python3 scripts/bench-sb3.py [--off-policy-steps
10000] [--on-policy-steps 40000]. Prints one line per algorithm: env steps/s over `learn`'s
wall time, the warm-up steps included as `bench` includes them.
"""

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise


class StandIn(gym.Env):
    """A day of 48 half-hours: the clock, a state of charge and six fixed features."""

    observation_space = gym.spaces.Box(0.0, 1.0, (8,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.soc = 0, 0.5
        return self._obs(), {}

    def _obs(self):
        return np.array([self.t / 48, self.soc, 0.5, 0.4, 0.3, 0.2, 0.1, 0.6], np.float32)

    def step(self, action):
        move = float(np.clip(action[0], -1.0, 1.0))
        self.soc = min(max(self.soc + 0.05 * move, 0.0), 1.0)
        self.t += 1
        price = 0.1 + 0.08 * np.sin(2 * np.pi * self.t / 48)
        return self._obs(), -price * move, False, self.t >= 48, {}


def off_policy(cls, steps):
    kwargs = dict(
        learning_rate=5e-4,
        buffer_size=10_000,
        learning_starts=500,
        batch_size=256,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=1,
        device="cpu",
    )
    if cls is not SAC:
        kwargs["action_noise"] = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))
    return cls("MlpPolicy", StandIn(), **kwargs), steps


def on_policy(cls, steps):
    env = make_vec_env(StandIn, n_envs=8, seed=1)
    policy_kwargs = dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.ReLU)
    common = dict(learning_rate=5e-4, policy_kwargs=policy_kwargs, seed=1, device="cpu")
    if cls is PPO:
        model = PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=10, **common)
    else:
        model = A2C(
            "MlpPolicy",
            env,
            n_steps=5,
            use_rms_prop=False,
            normalize_advantage=True,
            **common,
        )
    return model, steps


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--off-policy-steps", type=int, default=10_000)
    parser.add_argument("--on-policy-steps", type=int, default=40_000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"stable-baselines3 on torch {torch.__version__}, one thread")
    runs = [(cls, off_policy, args.off_policy_steps) for cls in (SAC, DDPG, TD3)]
    runs += [(cls, on_policy, args.on_policy_steps) for cls in (PPO, A2C)]
    for cls, make, steps in runs:
        model, steps = make(cls, steps)
        start = time.perf_counter()
        model.learn(total_timesteps=steps)
        seconds = time.perf_counter() - start
        print(f"SB3 {cls.__name__}: {steps / seconds:.0f} env steps/s ({steps} steps, {seconds:.1f} s)")


if __name__ == "__main__":
    main()
