"""Drive a Gymnasium env with an exported policy: ONNX Runtime and numpy, no torch.

    cprl-export runs/cprl_hopper_s0                            # -> runs/cprl_hopper_s0/policy.onnx
    python examples/run_onnx.py runs/cprl_hopper_s0/policy.onnx [--episodes N] [--seed S]

The env id (and its gym.make keyword arguments) come from the file's metadata, which
`cprl-export` writes. Each episode prints its return and its actuator energy. The env is the
harness's `cprl.envs.make_env` (numpy and MuJoCo only), whose energy meter integrates
|actuator force x velocity| over every physics substep as training and `cprl-eval` do; without
the harness installed, the plain Gymnasium env runs and the energy is not measured.

On a robot the loop is the same: feed the observation as a float32 [1, obs_dim] array to
`session.run`, send the returned action (already in the actuators' bounds) to the motors.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np
import onnxruntime


def load(path: str):
    """The ONNX Runtime session of an exported policy, and its metadata."""
    try:
        session = onnxruntime.InferenceSession(path, providers=["CPUExecutionProvider"])
    except Exception as err:  # noqa: BLE001 - a missing or damaged file
        sys.exit(f"run_onnx: error: {path}: cannot load ({type(err).__name__}: "
                 f"{' '.join(str(err).split())[:200]})")
    meta = session.get_modelmeta().custom_metadata_map
    if meta.get("format") != "cprl-onnx-policy":
        sys.exit(f"run_onnx: error: {path}: not written by cprl-export (no env in its metadata)")
    return session, meta


def act(session, obs: np.ndarray) -> np.ndarray:
    """One observation in, one action out (the graph takes a batch: here a batch of one)."""
    batch = np.asarray(obs, dtype=np.float32).reshape(1, -1)
    return session.run(["action"], {"obs": batch})[0][0]


def make_env(env_id: str, env_kwargs: dict):
    try:
        from cprl.envs import make_env as metered  # the harness's energy meter, no torch
    except ImportError:
        import gymnasium

        return gymnasium.make(env_id, **env_kwargs)
    return metered(env_id, env_kwargs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("onnx_file", help="a policy.onnx written by cprl-export")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    args = p.parse_args(argv)

    session, meta = load(args.onnx_file)
    env_id, env_kwargs = meta["env"], json.loads(meta.get("env_kwargs") or "{}")
    print(f"{meta['algo']} policy (step {meta['step']}) on {env_id}"
          + (f" {env_kwargs}" if env_kwargs else ""))
    env = make_env(env_id, env_kwargs)
    try:
        for episode in range(args.episodes):
            seed = args.seed + episode
            obs, info = env.reset(seed=seed)
            x0, total, energy, steps, done = info.get("x_root", math.nan), 0.0, 0.0, 0, False
            while not done:
                obs, reward, terminated, truncated, info = env.step(act(session, obs))
                total += float(reward)
                energy += float(info.get("energy", math.nan))
                steps += 1
                done = terminated or truncated
            distance = info.get("x_root", math.nan) - x0
            measured = (f"energy {energy:.3f} J, distance {distance:.3f} m"
                        if math.isfinite(energy) else "energy not measured (no cprl here)")
            print(f"episode {episode} (reset seed {seed}): return {total:.3f}, {measured}, "
                  f"{steps} steps")
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
