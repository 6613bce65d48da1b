"""SAC whose policy acts on a latent z ~ f(z|s) (the base of CPRL, RPC, VIB, non_cp).

The critics stay on the raw state, as in RPC. This file adds only the encoder; the
information terms live in each method's own file.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from cprl.agents.sac import SAC, Representation
from cprl.buffer import Batch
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

    def acting_modules(self) -> dict[str, nn.Module]:
        return {"actor": self.policy, "encoder": self.encoder}

    def policy_input(self, obs: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        mean, std = self.encoder(obs)
        return mean if noise is None else mean + std * noise

    def encode_pair(self, batch: Batch, streams: SeedStreams):
        """One encoder pass over [s; s']: reparameterized z, z' and f(.|s')'s moments."""
        b = batch.action.shape[1]
        mean, std = self.encoder(batch.obs_pair)
        z_both = mean + std * streams.normal(2 * b, self.cfg.latent_dim)
        return z_both[:, :b], z_both[:, b:], mean[:, b:], std[:, b:]

    def update_noise_shapes(self, batch_size: int) -> list[tuple[int, ...]]:
        return [(2 * batch_size, self.cfg.latent_dim)] + super().update_noise_shapes(batch_size)

    def represent(self, batch: Batch, streams: SeedStreams) -> Representation:
        # Only z' is used (pi acts on it), but z is drawn too so every latent method
        # consumes the same random numbers; the encoder learns through the actor loss.
        _, z_next, _, _ = self.encode_pair(batch, streams)
        return Representation(next_policy_input=z_next)


class KLConstrainedSAC(LatentSAC):
    """LatentSAC plus a KL term weighted by one dual lambda with the constraint KL <= c
    (`kl_constraint`): the common part of rpc and vib. Subclasses say which KL.

    - Actor/encoder loss:  + lambda mean KL_t
    - Dual:                L(lambda) = lambda (c - mean KL), so lambda rises while KL > c.
    lambda is log-parameterized from `dual_init` and clipped to [dual_min, dual_max]; it is
    logged in the `beta` column (the KL weight, as beta is CPRL's).
    """

    method_keys = LatentSAC.method_keys + ("kl_constraint", "dual_init", "dual_min",
                                           "dual_max", "dual_lr")
    logs = ("kl", "beta")

    def build_representation(self) -> None:
        super().build_representation()
        self.log_lambda = nn.Parameter(torch.full((self.n_seeds,),
                                                  math.log(self.cfg.dual_init)))

    def dual_parameters(self):
        return [self.log_lambda]

    def kl_weight(self) -> torch.Tensor:
        """lambda, [K, 1], a constant of the reward and the actor loss."""
        return self.log_lambda.detach().exp().unsqueeze(-1)

    def representation_loss(self, rep: Representation) -> torch.Tensor:
        return (self.kl_weight() * rep.terms["kl"]).mean(-1)  # + lambda KL

    def dual_loss(self, rep: Representation) -> torch.Tensor:
        kl = rep.terms["kl"].detach().mean(-1)
        return self.log_lambda.exp() * (self.cfg.kl_constraint - kl)  # lambda (c - KL)

    def dual_values(self) -> dict[str, torch.Tensor]:
        return {"beta": self.kl_weight().squeeze(-1)}
