"""VIB, a variational information bottleneck on the policy's input (SPEC section 3).

SAC on a latent z ~ f(z|s) (`LatentSAC`), plus one compression term and its multiplier:

- KL_t = KL(f(.|s_t+1) || N(0, I)) = 1/2 sum_d (sigma_d^2 + mu_d^2 - 1 - log sigma_d^2),
  analytic, in nats. The prior N(0, I) is fixed: it has no parameters and does not depend
  on (z_t, a_t), so VIB has no latent model and no score.
- Reward: unchanged, r* = 0.1 r exactly (the SAC core's); KL never enters the reward.
- Actor/encoder loss:  L = mean[eps log pi(a'|z') - min_i Q_i(s', a')] + lambda mean KL_t
- Dual, constraint KL <= c (`kl_constraint`, 1 nat by default):
                       L(lambda) = lambda (c - mean KL), so lambda rises while KL > c.
  lambda is log-parameterized, starts at `dual_init` (1e-6) and is clipped to
  [`dual_min`, `dual_max`] = [1e-6, 1e6] after every step.

Which state's KL: the bottleneck sits on the states the actor loss uses. With the core's RPC
index shift that loss acts on the next states s' (pi sees z' ~ f(.|s')), so KL_t is taken on
f(.|s_t+1), the very distribution the actor loss samples z' from. The train log's `kl` column
holds mean KL_t and `beta` holds lambda.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from cprl.agents.latent import LatentSAC
from cprl.agents.sac import Batch, Representation
from cprl.networks import gaussian_kl
from cprl.rng import SeedStreams


class VIB(LatentSAC):
    name = "vib"
    description = "SAC + KL(f(z|s) || N(0,I)) in the actor loss only, dual lambda on KL <= c"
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
        """lambda, [K, 1], a constant of the actor loss."""
        return self.log_lambda.detach().exp().unsqueeze(-1)

    def represent(self, batch: Batch, streams: SeedStreams) -> Representation:
        _, z_next, next_mean, next_std = self.encode_pair(batch, streams)
        # The prior's moments are constants, built afresh: N(0, I) has nothing to learn.
        kl = gaussian_kl(next_mean, next_std, torch.zeros_like(next_mean),
                         torch.ones_like(next_std))
        return Representation(next_policy_input=z_next, terms={"kl": kl})

    # shaped_reward: SAC's own 0.1 r, not overridden -- the bottleneck stays out of the reward.

    def representation_loss(self, rep: Representation) -> torch.Tensor:
        # + lambda KL: trains the encoder only.
        return (self.kl_weight() * rep.terms["kl"]).mean(-1)

    def dual_loss(self, rep: Representation) -> torch.Tensor:
        # L(lambda) = lambda (c - KL): its gradient lowers lambda while KL < c.
        kl = rep.terms["kl"].detach().mean(-1)
        return self.log_lambda.exp() * (self.cfg.kl_constraint - kl)

    def clamp_duals(self) -> None:
        with torch.no_grad():
            self.log_lambda.clamp_(math.log(self.cfg.dual_min), math.log(self.cfg.dual_max))

    def dual_values(self) -> dict[str, torch.Tensor]:
        return {"beta": self.kl_weight().squeeze(-1)}
