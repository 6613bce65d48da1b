"""VIB, a variational information bottleneck on the policy's input (SPEC section 3).

SAC on a latent z ~ f(z|s) (`LatentSAC`), plus one compression term and its multiplier:

- KL_t = KL(f(.|s_t+1) || N(0, I)) = 1/2 sum_d (sigma_d^2 + mu_d^2 - 1 - log sigma_d^2),
  analytic, in nats. The prior N(0, I) is fixed: it has no parameters and does not depend
  on (z_t, a_t), so VIB has no latent model and no score.
- Reward: unchanged, r* = 0.1 r exactly (the SAC core's); KL never enters the reward.
- Actor/encoder loss:  L = mean[eps log pi(a'|z') - min_i Q_i(s', a')] + lambda mean KL_t
- Dual, constraint KL <= c (`kl_constraint`, 1 nat by default):
                       L(lambda) = lambda (c - mean KL), so lambda rises while KL > c.
  The lambda machinery is `KLConstrainedSAC`'s, shared with rpc; this file adds the prior.

Which state's KL: the bottleneck sits on the states the actor loss uses. With the core's RPC
index shift that loss acts on the next states s' (pi sees z' ~ f(.|s')), so KL_t is taken on
f(.|s_t+1), the very distribution the actor loss samples z' from. The train log's `kl` column
holds mean KL_t and `beta` holds lambda.
"""

from __future__ import annotations

import torch

from cprl.agents.latent import KLConstrainedSAC
from cprl.agents.sac import Representation
from cprl.buffer import Batch
from cprl.networks import gaussian_kl
from cprl.rng import SeedStreams


class VIB(KLConstrainedSAC):
    name = "vib"
    description = "SAC + KL(f(z|s) || N(0,I)) in the actor loss only, dual lambda on KL <= c"

    def represent(self, batch: Batch, streams: SeedStreams) -> Representation:
        _, z_next, next_mean, next_std = self.encode_pair(batch, streams)
        # The prior's moments are constants, built afresh: N(0, I) has nothing to learn.
        kl = gaussian_kl(next_mean, next_std, torch.zeros_like(next_mean),
                         torch.ones_like(next_std))
        return Representation(next_policy_input=z_next, terms={"kl": kl})

    # shaped_reward: SAC's own 0.1 r, not overridden -- the bottleneck stays out of the reward.
