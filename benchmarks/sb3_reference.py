"""Stable-Baselines3 SAC as the reference, measured by the harness's own evaluation.

Trains SB3 SAC on the same tasks, seeds and budget as `sweeps/repro.yaml` and writes SPEC
section 7 files, so `cprl-report` reads it beside our methods (as the reference `sb3_sac`):

    python benchmarks/sb3_reference.py --out results/repro              # 2 envs x 3 seeds
    python benchmarks/sb3_reference.py --envs Hopper-v5 --seeds 0 --steps 20000 --out /tmp/x

SB3's settings follow SPEC section 3 where SB3 has the knob: 2x256 MLPs, lr 3e-4, batch 256,
buffer 1M, learning_starts 10k (uniform-random actions), gamma 0.99, tau 0.005, automatic
temperature (initial 1.0) with target -dim(A), one update per env step. SB3 has no reward
scale: its rewards are unscaled, which is SB3's own default and part of what is compared.

Every `--eval-every` steps the policy is evaluated by `cprl.train.evaluate`: the same reset
seeds (`eval_reset_seed(seed, step, episode)`), the same deterministic action (tanh of the
Gaussian mean), the same EnergyMeter, CoT and bzip2 code, and the same eval.csv columns and
trajectories.npz. train.csv holds SB3's critic and actor losses and temperature, averaged
over each log interval (kl, nce, alpha, beta stay empty). As in our runs, tb/ holds the same rows
as TensorBoard scalars (`--no-tensorboard`: none).

Each run is one process with `--threads` torch threads (default 1); `--jobs` runs that many
at once. A run writes into a hidden `.<name>.partial/` folder and is renamed to `<name>/`
only when it has finished, so an interrupted run leaves nothing the report could mistake for
a result. The same command skips finished runs and resumes unfinished ones from their last
checkpoint (`--checkpoint-every`, default 10,000 steps; 0: none, restart from step 0).

A checkpoint is taken in SB3's callback of step N, after that step's evaluation and log
rows: SB3 has then collected N - 1 transitions into its buffer and made the updates of
those, so the checkpoint holds N - 1 steps (the networks, the three optimizers, the log
temperature, the filled part of the replay buffer, and the torch, numpy, python and
action-space random states). As in our runs, the resumed run starts a new training episode
(reset seed `train_reset_seed(seed, N - 1)`); it collects step N again and keeps the rows
already logged through step N, so eval.csv and train.csv lose and repeat no row.
provenance.json records each attempt and the step it started from; timing.json's wall_s
adds up the attempts.

SB3 is an optional extra: pip install -c constraints-cpu.txt -e ".[bench]".
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

ALGO = "sb3_sac"
REPLAY_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
DEFAULT_ENVS = ("Hopper-v5", "HalfCheetah-v5")


def run_name(env: str, seed: int) -> str:
    return f"{ALGO}_{env}_s{seed}"


def sb3_settings(args) -> dict:
    """What SB3's SAC is given; config.json records it."""
    return {"policy": "MlpPolicy", "net_arch": [256, 256], "learning_rate": 3e-4,
            "batch_size": 256, "buffer_size": 1_000_000, "learning_starts": args.learning_starts,
            "gamma": 0.99, "tau": 0.005, "ent_coef": "auto", "target_entropy": "auto (-dim(A))",
            "train_freq": 1, "gradient_steps": 1, "target_update_interval": 1}


class SB3Actor:
    """`cprl.train.evaluate`'s agent interface over an SB3 policy: deterministic actions in
    [-1, 1] (SB3's squashed space; `ActionScale` maps them onto the env's bounds exactly as
    SB3's `unscale_action` would)."""

    def __init__(self, model, seed: int):
        self.model, self.seeds = model, [seed]

    def act(self, obs, _streams):
        import torch

        with torch.no_grad():  # obs [K=1, 1, obs_dim]
            action = self.model.policy.actor(obs.reshape(1, -1), deterministic=True)
        return action.reshape(1, 1, -1)


class SB3Replay:
    """The filled part of SB3's replay buffer, saved and loaded where
    `cprl.train.write_checkpoint` puts a buffer (SB3's own `save_replay_buffer` pickles all
    1M preallocated rows: 2.8 GB on Humanoid)."""

    def __init__(self, replay):
        self.replay = replay

    def save(self, folder: Path) -> None:
        import numpy as np

        n = self.replay.buffer_size if self.replay.full else self.replay.pos
        folder.mkdir(parents=True)
        np.savez(folder / "replay.npz", pos=self.replay.pos, full=self.replay.full,
                 **{name: getattr(self.replay, name)[:n] for name in REPLAY_ARRAYS})

    def load(self, folder: Path) -> None:
        import numpy as np

        with np.load(folder / "replay.npz") as saved:
            for name in REPLAY_ARRAYS:
                getattr(self.replay, name)[:len(saved[name])] = saved[name]
            self.replay.pos, self.replay.full = int(saved["pos"]), bool(saved["full"])


def checkpoint_state(model, collected: int, logged_through: int, wall_s: float) -> dict:
    """Everything but the replay buffer, as tensors and plain values (torch.load with
    weights_only=True reads it)."""
    import random

    import numpy as np
    import torch

    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"collected": collected, "logged_through": logged_through, "wall_s": wall_s,
            "n_updates": model._n_updates, "episode_num": model._episode_num,
            "policy": model.policy.state_dict(),
            "actor_optimizer": model.actor.optimizer.state_dict(),
            "critic_optimizer": model.critic.optimizer.state_dict(),
            "ent_coef_optimizer": model.ent_coef_optimizer.state_dict(),
            "log_ent_coef": model.log_ent_coef.detach().clone(),
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": [name, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, cached],
            "python_rng": random.getstate(),
            "action_space_rng": model.action_space.np_random.bit_generator.state}


def restore_state(model, state: dict) -> None:
    """The inverse of `checkpoint_state`, onto a model built with the same settings."""
    import random

    import numpy as np
    import torch

    model.policy.load_state_dict(state["policy"])
    model.actor.optimizer.load_state_dict(state["actor_optimizer"])
    model.critic.optimizer.load_state_dict(state["critic_optimizer"])
    model.ent_coef_optimizer.load_state_dict(state["ent_coef_optimizer"])
    with torch.no_grad():
        model.log_ent_coef.copy_(state["log_ent_coef"])
    model.num_timesteps = state["collected"]
    model._n_updates, model._episode_num = state["n_updates"], state["episode_num"]
    torch.set_rng_state(state["torch_rng"])
    name, keys, pos, has_gauss, cached = state["numpy_rng"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    random.setstate(state["python_rng"])
    model.action_space.np_random.bit_generator.state = state["action_space_rng"]


def train_one(env_id: str, seed: int, steps: int, out: Path, args) -> float:
    """One SB3 run, written into `out` (SPEC section 7 files), resumed from out/checkpoint
    when there is one. Returns the wall seconds of all its attempts."""
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from cprl import provenance
    from cprl.envs import make_env
    from cprl.logger import EVAL_COLUMNS, TRAIN_COLUMNS, CsvLog, ScalarEvents, write_atomic
    from cprl.train import (
        CHECKPOINT_FILE,
        ActionScale,
        _save_npz,
        evaluate,
        recover_checkpoint,
        train_reset_seed,
        write_checkpoint,
    )

    start_time = time.perf_counter()
    torch.set_num_threads(args.threads)
    torch.manual_seed(seed)
    settings = sb3_settings(args)
    train_env, eval_env = make_env(env_id, args.env_kwargs), make_env(env_id, args.env_kwargs)
    act_dim = int(np.prod(train_env.action_space.shape))
    config = {"algo": ALGO, "env": env_id, "env_kwargs": args.env_kwargs, "seed": seed,
              "steps": steps,
              "learning_starts": args.learning_starts, "batch_size": settings["batch_size"],
              "eval_every": args.eval_every, "eval_episodes": args.eval_episodes,
              "reference": True, "implementation": "stable-baselines3",
              "sb3_version": stable_baselines3.__version__, "torch_version": torch.__version__,
              "target_entropy": -float(act_dim), "threads": args.threads, "sb3": settings}
    checkpoint_dir = out / "checkpoint"
    recover_checkpoint(checkpoint_dir)
    saved = None
    if (checkpoint_dir / CHECKPOINT_FILE).exists():
        saved = torch.load(checkpoint_dir / CHECKPOINT_FILE, weights_only=True)
        before = json.loads((out / "config.json").read_text())
        changed = sorted(k for k in set(config) | set(before)
                         if k != "threads" and config.get(k) != before.get(k))
        if changed:
            raise SystemExit(f"sb3_reference: error: {out}: the checkpoint was made with other "
                             f"settings ({', '.join(changed)}); delete the folder to start over")
    else:  # a new run, or one killed before its first checkpoint: start over
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        write_atomic(out / "config.json", json.dumps(config, indent=2) + "\n")
    collected = saved["collected"] if saved else 0
    logged_through = saved["logged_through"] if saved else 0
    provenance.record(out, provenance.attempt(torch.get_num_threads(), "cpu", collected,
                                              extra_packages=("stable-baselines3",)),
                      fresh=saved is None)
    tb = ScalarEvents(out / "tb") if args.tensorboard else None  # the CSV rows, as our runs
    eval_log = CsvLog(out / "eval.csv", EVAL_COLUMNS, tb)
    train_log = CsvLog(out / "train.csv", TRAIN_COLUMNS, tb)
    for log in (eval_log, train_log):
        log.resume(logged_through) if saved else log.start()

    model = SAC(settings["policy"], train_env, learning_rate=settings["learning_rate"],
                buffer_size=settings["buffer_size"], learning_starts=args.learning_starts,
                batch_size=settings["batch_size"], tau=settings["tau"],
                gamma=settings["gamma"], train_freq=1, gradient_steps=1, ent_coef="auto",
                target_entropy="auto", target_update_interval=1,
                policy_kwargs={"net_arch": settings["net_arch"]}, seed=seed, device="cpu",
                verbose=0)
    replay = SB3Replay(model.replay_buffer)
    if saved:
        restore_state(model, saved)
        replay.load(checkpoint_dir / "buffer")
        model.env.seed(train_reset_seed(seed, collected))  # learn() resets: a new episode
    scale = ActionScale(eval_env.action_space)
    eval_cfg = SimpleNamespace(eval_episodes=args.eval_episodes)
    actor = SB3Actor(model, seed)

    class Harness(BaseCallback):
        """Log intervals (train.csv) and the harness's evaluation (eval.csv)."""

        def _on_training_start(self) -> None:
            self.sums: dict[str, float] = {}
            self.n = 0
            self.t0, self.step0 = time.perf_counter(), collected

        def _on_step(self) -> bool:
            step = self.num_timesteps
            if step <= logged_through:  # a resumed run's step N: its rows are kept
                return True
            # SB3 records the last update's means here; this step's update runs after it.
            values = self.model.logger.name_to_value
            if "train/critic_loss" in values:
                for ours, theirs in (("critic_loss", "train/critic_loss"),
                                     ("actor_loss", "train/actor_loss"),
                                     ("entropy_coef", "train/ent_coef")):
                    self.sums[ours] = self.sums.get(ours, 0.0) + float(values[theirs])
                self.n += 1
            if step % args.log_every == 0 or step == steps:
                now = time.perf_counter()
                sps = (step - self.step0) / max(now - self.t0, 1e-9)
                self.t0, self.step0 = now, step
                if self.n:
                    row = {k: v / self.n for k, v in self.sums.items()}
                    if not all(math.isfinite(v) for v in row.values()):
                        raise RuntimeError(f"SB3 SAC diverged at step {step}: {row}")
                    train_log.write({**row, "step": step, "sps": sps})
                    self.sums, self.n = {}, 0
            if step % args.eval_every == 0 or step == steps:
                rows, trajectories = evaluate(actor, [eval_env], scale, eval_cfg, step,
                                              torch.device("cpu"))
                eval_log.write(rows[0])
                _save_npz(out / "trajectories.npz", trajectories[0])
                print(f"{out.name}: step {step:,} return {rows[0]['return_mean']:.1f}",
                      file=sys.stderr, flush=True)
            if args.checkpoint_every and step % args.checkpoint_every == 0 and step < steps:
                # This step's transition is stored, and its update made, after this callback.
                assert self.model.replay_buffer.pos == step - 1 or self.model.replay_buffer.full
                wall = prior_wall + time.perf_counter() - start_time
                write_checkpoint(checkpoint_dir, checkpoint_state(self.model, step - 1, step,
                                                                  wall), replay)
            return True

    prior_wall = saved["wall_s"] if saved else 0.0
    try:
        model.learn(total_timesteps=steps - collected, callback=Harness(), log_interval=None,
                    reset_num_timesteps=saved is None, progress_bar=False)
    finally:
        eval_log.close()
        train_log.close()
        train_env.close()
        eval_env.close()
    shutil.rmtree(checkpoint_dir, ignore_errors=True)  # finished: the buffer is not needed
    return prior_wall + time.perf_counter() - start_time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--learning-starts", type=int, default=10_000)
    p.add_argument("--eval-every", type=int, default=10_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--log-every", type=int, default=1_000)
    p.add_argument("--checkpoint-every", type=int, default=10_000,
                   help="steps between checkpoints (a multiple of --eval-every keeps the "
                        "kept rows whole); 0: none")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--jobs", type=int, default=1, help="runs at once, one process each")
    p.add_argument("--no-tensorboard", dest="tensorboard", action="store_false",
                   help="write no tb/ (TensorBoard events of the CSV rows)")
    p.add_argument("--env-kwargs", default="{}", metavar="JSON",
                   help="gym.make keyword arguments, as the env_kwargs config key, e.g. "
                        "'{\"ctrl_cost_weight\": 0.0}'")
    p.add_argument("--out", type=Path, required=True, help="e.g. results/repro")
    p.add_argument("--worker", nargs=2, metavar=("ENV", "SEED"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    from cprl.config import coerce_value
    from cprl.errors import ConfigError

    try:
        args.env_kwargs = coerce_value("env_kwargs", args.env_kwargs, typed=False)
    except ConfigError as err:
        print(f"sb3_reference: error: --env-kwargs: {err}", file=sys.stderr)
        return 2

    if args.worker:  # one run, in this process
        env_id, seed = args.worker[0], int(args.worker[1])
        final = args.out / run_name(env_id, seed)
        partial = args.out / f".{final.name}.partial"
        wall_s = train_one(env_id, seed, args.steps, partial, args)
        # Not in config.json: it differs between seeds and would read as a grid key.
        (partial / "timing.json").write_text(json.dumps(
            {"wall_s": round(wall_s, 1), "threads": args.threads}) + "\n")
        partial.rename(final)
        return 0

    from cprl.envs import check_env_id

    for env_id in args.envs:
        try:
            check_env_id(env_id, args.env_kwargs)
        except ConfigError as err:
            flag = "--env-kwargs" if err.field == "env_kwargs" else "--envs"
            print(f"sb3_reference: error: {flag}: {err}", file=sys.stderr)
            return 2
    args.out.mkdir(parents=True, exist_ok=True)
    todo = [(e, s) for e in args.envs for s in args.seeds
            if not (args.out / run_name(e, s) / "eval.csv").exists()]
    done = len(args.envs) * len(args.seeds) - len(todo)
    resumed = sum((args.out / f".{run_name(e, s)}.partial" / "checkpoint").exists()
                  for e, s in todo)
    print(f"sb3_reference: {len(todo)} run(s) to train ({resumed} from a checkpoint), "
          f"{done} finished earlier -> {args.out}", file=sys.stderr)
    forward = ["--steps", args.steps, "--learning-starts", args.learning_starts,
               "--checkpoint-every", args.checkpoint_every,
               "--eval-every", args.eval_every, "--eval-episodes", args.eval_episodes,
               "--log-every", args.log_every, "--threads", args.threads, "--out", args.out,
               "--env-kwargs", json.dumps(args.env_kwargs),
               *([] if args.tensorboard else ["--no-tensorboard"])]
    running: list[tuple[subprocess.Popen, str]] = []
    failed = []
    while todo or running:
        while todo and len(running) < args.jobs:
            env_id, seed = todo.pop(0)
            cmd = [sys.executable, __file__, "--worker", env_id, str(seed), *map(str, forward)]
            running.append((subprocess.Popen(cmd), run_name(env_id, seed)))
        time.sleep(1.0)
        for proc, name in list(running):
            if proc.poll() is not None:
                running.remove((proc, name))
                print(f"sb3_reference: {name} {'finished' if proc.returncode == 0 else 'FAILED'}",
                      file=sys.stderr, flush=True)
                if proc.returncode != 0:
                    failed.append(name)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
