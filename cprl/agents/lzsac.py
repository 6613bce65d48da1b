"""LZ-SAC, SAC with a compression prior on action sequences (Saanum et al., NeurIPS 2023).

Plain SAC on raw states (pi(a|s), no encoder), plus one bonus with no gradient:

- Quantize: q(a) = floor(a * `lz_quantization`) (100 by default), as float32, on the policy's
  [-1, 1] actions as the replay buffer stores them.
- History: h = the last n actions of the transition's own episode, up to and including a_t,
  n = min(L, actions the episode has in the ring). L is drawn once per update, uniformly in
  [`lz_window_min`, `lz_window_max`] = [3, 49], from each seed's own random stream.
- Bonus of the next action a' ~ pi(.|s'), `lz_bonus: saved` (default, SPEC section 3):
      b(a') = 4 dim(A) - (len C(q(h) ++ q(a')) - len C(q(h)))   [bytes]
  the bytes C saves on a' against storing it raw (4 bytes per float32 dimension): a code
  length gain log p(a'|h) - log u(a') over a uniform code, about 0 for a surprising a' and
  up to 4 dim(A) for a predictable one. `lz_bonus: official` drops the 4 dim(A), as the
  official code does; that is a per-step cost of about -4 dim(A) on tasks that terminate
  (docs/methods.md). C is `lz_compressor`: lz4 (LZ4 frame format, `lz4.frame.compress`,
  default), zlib or bz2.
- Critic target: y = 0.1 r + gamma (1 - d)(min_i Qbar_i(s', a') - eps log pi(a'|s') + eps b(a'))
- Actor loss:    L = mean[eps log pi(a'|s') - min_i Q_i(s', a') - eps b(a')]
  b has no gradient, so it shapes the policy only through Q.

No KL, NCE or multipliers: the train log's kl, nce, alpha and beta columns stay empty.

The replay buffer serves the histories (`ReplayBuffer.action_history`; the trainer asks for
them because `needs_action_history` is set): windows never cross an episode start and never
read a ring slot older than the oldest live one.
"""

from __future__ import annotations

import bz2
import zlib

import lz4.frame
import numpy as np
import torch

from cprl.agents.sac import SAC, Representation
from cprl.buffer import Batch
from cprl.rng import SeedStreams

COMPRESSORS = {"lz4": lz4.frame.compress, "zlib": zlib.compress, "bz2": bz2.compress}
HISTORY_KEY = "action_history"  # Batch.extras: (actions [K, B, W, act], length [K, B])


class LZSAC(SAC):
    name = "lzsac"
    description = "SAC + bonus of the LZ4 bytes compression saves on the next action"
    method_keys = ("lz_quantization", "lz_window_min", "lz_window_max", "lz_compressor",
                   "lz_bonus")
    logs = ()
    needs_action_history = True  # the trainer puts buffer windows into Batch.extras

    def build_representation(self) -> None:
        """No networks: only the compressor."""
        self.compress = COMPRESSORS[self.cfg.lz_compressor]

    @property
    def history_window(self) -> int:
        """How many past actions the buffer must serve per sample (the longest window)."""
        return self.cfg.lz_window_max

    def draw_windows(self, streams: SeedStreams) -> np.ndarray:
        """This update's window length L, one per seed from its own stream: [K] ints."""
        lo, hi = self.cfg.lz_window_min, self.cfg.lz_window_max
        return streams.integers(hi - lo + 1, 1)[:, 0].cpu().numpy() + lo

    def represent(self, batch: Batch, streams: SeedStreams) -> Representation:
        batch.extras["lz_window"] = self.draw_windows(streams)
        return Representation(next_policy_input=batch.next_obs)

    def compression_bonus(self, history: torch.Tensor, length: torch.Tensor,
                          next_action: torch.Tensor, windows: np.ndarray) -> np.ndarray:
        """b(a') for every sample: [K, B] float32 bytes.

        history [K, B, W, act] right-aligned (last `length` entries valid), next_action
        [K, B, act], windows [K]. One numpy op quantizes all windows; each sample then needs
        two compress calls, made on zero-copy slices of one contiguous byte buffer."""
        k, b, w, act = history.shape
        seq = np.empty((k, b, w + 1, act), dtype=np.float32)
        seq[:, :, :w] = history.numpy()
        seq[:, :, w] = next_action.detach().cpu().numpy()
        np.floor(seq * np.float32(self.cfg.lz_quantization), out=seq)
        data = memoryview(seq.reshape(-1).view(np.uint8))
        n = np.minimum(length.cpu().numpy(), windows.reshape(k, 1)).reshape(-1)
        row = act * 4  # bytes of one quantized action
        end_history = (np.arange(k * b) * (w + 1) + w) * row  # a' starts here in each sample
        start = end_history - n * row
        compress = self.compress
        extra = np.empty(k * b, dtype=np.float32)
        for i, (s, m) in enumerate(zip(start.tolist(), end_history.tolist(), strict=True)):
            extra[i] = len(compress(data[s:m + row])) - len(compress(data[s:m]))
        raw = row if self.cfg.lz_bonus == "saved" else 0  # 4 dim(A): a' stored uncompressed
        return raw - extra.reshape(k, b)

    def lz_bonus(self, batch: Batch, next_action: torch.Tensor) -> torch.Tensor:
        """b(a') [K, B] on the agent's device, computed once per batch and cached."""
        if "lz_bonus" not in batch.extras:
            if HISTORY_KEY not in batch.extras:
                raise KeyError(f"lzsac needs Batch.extras[{HISTORY_KEY!r}] from "
                               "ReplayBuffer.action_history (the trainer adds it when "
                               "agent.needs_action_history)")
            history, length = batch.extras[HISTORY_KEY]
            windows = batch.extras.get("lz_window")
            if windows is None:
                windows = np.full(self.n_seeds, self.cfg.lz_window_max)
            bonus = self.compression_bonus(history, length, next_action, windows)
            batch.extras["lz_bonus"] = torch.from_numpy(bonus).to(next_action.device)
        return batch.extras["lz_bonus"]

    def target_bonus(self, batch: Batch, next_action: torch.Tensor) -> torch.Tensor:
        return self.lz_bonus(batch, next_action)  # + eps b(a') in the soft value

    def actor_bonus(self, batch: Batch, next_action: torch.Tensor) -> torch.Tensor:
        return self.lz_bonus(batch, next_action)  # - eps b(a') in the actor loss, no gradient
