"""RPC, robust predictable control (Eysenbach, Salakhutdinov and Levine, NeurIPS 2021).

SAC on a latent z ~ f(z|s) (`LatentSAC`), plus one compression term and its multiplier:

- KL_t = KL(f(.|s_t+1) || q(.|z_t, a_t)), z_t ~ f(.|s_t), with CPRL's residual latent model q
  (`LatentModel`); z_t enters q without gradient unless `model_input_grad`.
- Reward, no gradient:          r*_t = 0.1 (r_t - lambda KL_t)
- Actor/encoder/model loss:     L = mean[eps log pi(a'|z') - min_i Q_i(s', a')] + lambda mean KL_t
- Dual, constraint KL <= c (`kl_constraint`, 1 nat by default):
                                L(lambda) = lambda (c - mean KL), so lambda rises while KL > c.
  lambda is log-parameterized, starts at `dual_init` (1e-6) and is clipped to
  [`dual_min`, `dual_max`] = [1e-6, 1e6] after every step.

No InfoNCE term and no score parameters. The train log's `kl` column holds mean KL_t and
`beta` holds lambda (the KL weight, as beta is CPRL's).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from cprl.agents.latent import LatentSAC
from cprl.agents.sac import Batch, Representation
from cprl.networks import LatentModel, gaussian_kl
from cprl.rng import SeedStreams


class RPC(LatentSAC):
    name = "rpc"
    description = "SAC + KL(f(z'|s') || q(z'|z,a)) in reward and loss, dual lambda on KL <= c"
    method_keys = LatentSAC.method_keys + ("kl_constraint", "model_input_grad", "dual_init",
                                           "dual_min", "dual_max", "dual_lr")
    logs = ("kl", "beta")

    def build_representation(self) -> None:
        super().build_representation()
        cfg, k = self.cfg, self.n_seeds
        self.model = LatentModel(k, cfg.latent_dim, self.act_dim, cfg.hidden_size,
                                 cfg.mean_bound, cfg.std_min, cfg.std_max)
        self.log_lambda = nn.Parameter(torch.full((k,), math.log(cfg.dual_init)))

    def init_order(self):
        return [self.critic, self.encoder, self.model, self.policy]

    def representation_parameters(self):
        return list(self.encoder.parameters()) + list(self.model.parameters())

    def dual_parameters(self):
        return [self.log_lambda]

    def kl_weight(self) -> torch.Tensor:
        """lambda, [K, 1], a constant of the reward and the actor loss."""
        return self.log_lambda.detach().exp().unsqueeze(-1)

    def represent(self, batch: Batch, streams: SeedStreams) -> Representation:
        z, z_next, next_mean, next_std = self.encode_pair(batch, streams)
        model_input = z if self.cfg.model_input_grad else z.detach()
        pred_mean, pred_std = self.model(model_input, batch.action)
        kl = gaussian_kl(next_mean, next_std, pred_mean, pred_std)  # [K, B], nats
        return Representation(next_policy_input=z_next, terms={"kl": kl})

    def shaped_reward(self, batch: Batch, rep: Representation) -> torch.Tensor:
        # r* = 0.1 (r - lambda KL), a constant of the critic loss.
        return self.cfg.reward_scale * (batch.reward - self.kl_weight() * rep.terms["kl"].detach())

    def representation_loss(self, rep: Representation) -> torch.Tensor:
        # + lambda KL: trains the encoder (through f(.|s'), and through z_t when
        # model_input_grad) and the model; the policy and the critics get no gradient from it.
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
