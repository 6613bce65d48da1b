"""SAC whose policy acts on a latent z ~ f(z|s) (the base of CPRL, RPC, VIB, non_cp).

The critics stay on the raw state, as in RPC. This file adds only the encoder; the
information terms live in each method's own file.
"""

from __future__ import annotations

import torch

from cprl.agents.sac import SAC, Batch, Representation
from cprl.networks import GaussianEncoder
from cprl.rng import SeedStreams


class LatentSAC(SAC):
    name = "non_cp"
    description = "CPRL's networks with both information terms off (alpha = beta = 0)"
    method_keys = ("latent_dim", "mean_bound", "std_min", "std_max")

    policy_input_dim = property(lambda self: self.cfg.latent_dim)

    def build_representation(self) -> None:
        cfg = self.cfg
        self.encoder = GaussianEncoder(self.n_seeds, self.obs_dim, cfg.latent_dim,
                                       cfg.hidden_size, cfg.mean_bound, cfg.std_min,
                                       cfg.std_max)

    def init_order(self):
        return [self.critic, self.encoder, self.policy]

    def representation_parameters(self):
        return list(self.encoder.parameters())

    def latent_noise_dim(self) -> int:
        return self.cfg.latent_dim

    def policy_input(self, obs: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        mean, std = self.encoder(obs)
        return mean if noise is None else mean + std * noise

    def encode_pair(self, batch: Batch, streams: SeedStreams):
        """One encoder pass over [s; s']: reparameterized z, z' and f(.|s')'s moments."""
        b = batch.action.shape[1]
        mean, std = self.encoder(batch.obs_pair)
        z_both = mean + std * streams.normal(2 * b, self.cfg.latent_dim)
        return z_both[:, :b], z_both[:, b:], mean[:, b:], std[:, b:]

    def represent(self, batch: Batch, streams: SeedStreams) -> Representation:
        # Only z' is used (pi acts on it), but z is drawn too so every latent method
        # consumes the same random numbers; the encoder learns through the actor loss.
        _, z_next, _, _ = self.encode_pair(batch, streams)
        return Representation(next_policy_input=z_next)
