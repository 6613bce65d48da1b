"""RPC, robust predictable control (Eysenbach, Salakhutdinov and Levine, NeurIPS 2021).

SAC on a latent z ~ f(z|s) (`LatentSAC`), plus one compression term and its multiplier:

- KL_t = KL(f(.|s_t+1) || q(.|z_t, a_t)), z_t ~ f(.|s_t), with CPRL's residual latent model q
  (`LatentModel`); z_t enters q without gradient unless `model_input_grad`.
- Reward, no gradient:          r*_t = 0.1 (r_t - lambda KL_t)
- Actor/encoder/model loss:     L = mean[eps log pi(a'|z') - min_i Q_i(s', a')] + lambda mean KL_t
- Dual, constraint KL <= c (`kl_constraint`, 1 nat by default):
                                L(lambda) = lambda (c - mean KL), so lambda rises while KL > c.
  The lambda machinery (actor-loss term, dual, clipping, logging) is `KLConstrainedSAC`'s,
  shared with vib; this file adds the latent model and the reward term.

No InfoNCE term and no score parameters. The train log's `kl` column holds mean KL_t and
`beta` holds lambda (the KL weight, as beta is CPRL's).
"""

from __future__ import annotations

import torch

from cprl.agents.latent import KLConstrainedSAC
from cprl.agents.sac import Representation
from cprl.buffer import Batch
from cprl.networks import LatentModel, gaussian_kl
from cprl.rng import SeedStreams


class RPC(KLConstrainedSAC):
    name = "rpc"
    description = "SAC + KL(f(z'|s') || q(z'|z,a)) in reward and loss, dual lambda on KL <= c"
    method_keys = KLConstrainedSAC.method_keys + ("model_input_grad",)

    def build_representation(self) -> None:
        super().build_representation()
        cfg = self.cfg
        self.model = LatentModel(self.n_seeds, cfg.latent_dim, self.act_dim, cfg.hidden_size,
                                 cfg.mean_bound, cfg.std_min, cfg.std_max)

    def init_order(self):
        return [self.critic, self.encoder, self.model, self.policy]

    def representation_parameters(self):
        return list(self.encoder.parameters()) + list(self.model.parameters())

    def represent(self, batch: Batch, streams: SeedStreams) -> Representation:
        z, z_next, next_mean, next_std = self.encode_pair(batch, streams)
        model_input = z if self.cfg.model_input_grad else z.detach()
        pred_mean, pred_std = self.model(model_input, batch.action)
        kl = gaussian_kl(next_mean, next_std, pred_mean, pred_std)  # [K, B], nats
        return Representation(next_policy_input=z_next, terms={"kl": kl})

    def shaped_reward(self, batch: Batch, rep: Representation) -> torch.Tensor:
        # r* = 0.1 (r - lambda KL), a constant of the critic loss.
        return self.cfg.reward_scale * (batch.reward - self.kl_weight() * rep.terms["kl"].detach())
