"""CPRL: SAC on a latent z whose reward gains two lower bounds on I(z_t+1; z_t, a_t).

Its difference from SAC, all here:
- KL bound (Eq. B5): KL_t = KL(f(.|s_t+1) || q(.|z_t, a_t)), I_KL = -KL_t.
- InfoNCE bound (Eq. B6): NCE_t = log h_tt - logsumexp_j log h_tj, bilinear score.
- Reward (Eq. B11): r* = 0.1 (r - alpha beta KL + alpha NCE), no gradient.
- Actor/encoder/model/score loss (Eq. C5): + alpha beta KL - alpha NCE.
- Duals (Eq. C7-C8): L(alpha) = alpha (NCE - I_m), L(beta) = beta (-KL - I_n).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from cprl.agents.latent import LatentSAC
from cprl.agents.sac import Representation
from cprl.buffer import Batch
from cprl.networks import BilinearScore, LatentModel, gaussian_kl, info_nce
from cprl.rng import SeedStreams


class CPRL(LatentSAC):
    name = "cprl"
    description = "SAC + KL and InfoNCE predictive-information bounds, dual alpha and beta"
    method_keys = LatentSAC.method_keys + ("I_m", "I_n", "model_input_grad", "dual_init",
                                           "dual_min", "dual_max", "dual_lr")
    logs = ("kl", "nce", "alpha", "beta")
    use_nce = True  # non_infonce turns this off (alpha fixed to 1)

    def build_representation(self) -> None:
        super().build_representation()
        cfg, k = self.cfg, self.n_seeds
        self.model = LatentModel(k, cfg.latent_dim, self.act_dim, cfg.hidden_size,
                                 cfg.mean_bound, cfg.std_min, cfg.std_max)
        self.score = BilinearScore(k, cfg.latent_dim, self.act_dim) if self.use_nce else None
        log_init = math.log(cfg.dual_init)
        self.log_alpha = nn.Parameter(torch.full((k,), log_init)) if self.use_nce else None
        self.log_beta = nn.Parameter(torch.full((k,), log_init))

    def init_order(self):
        nets = [self.critic, self.encoder, self.model, self.policy]
        return nets + ([self.score] if self.use_nce else [])

    def representation_parameters(self):
        params = list(self.encoder.parameters()) + list(self.model.parameters())
        return params + (list(self.score.parameters()) if self.use_nce else [])

    def dual_parameters(self):
        return [p for p in (self.log_alpha, self.log_beta) if p is not None]

    def multipliers(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(alpha, beta), [K, 1] each, as constants of the reward and the actor loss."""
        alpha = (self.log_alpha.detach().exp() if self.use_nce
                 else torch.ones_like(self.log_beta))
        return alpha.unsqueeze(-1), self.log_beta.detach().exp().unsqueeze(-1)

    def represent(self, batch: Batch, streams: SeedStreams) -> Representation:
        z, z_next, next_mean, next_std = self.encode_pair(batch, streams)
        model_input = z if self.cfg.model_input_grad else z.detach()  # RPC: no grad via q's input
        pred_mean, pred_std = self.model(model_input, batch.action)
        terms = {"kl": gaussian_kl(next_mean, next_std, pred_mean, pred_std)}  # Eq. B5
        if self.use_nce:
            terms["nce"] = info_nce(self.score(z, batch.action, z_next))  # Eq. B6
        return Representation(next_policy_input=z_next, terms=terms)

    def information_bonus(self, rep: Representation) -> torch.Tensor:
        """-alpha beta KL + alpha NCE: the bracket shared by Eq. B11 and Eq. C5."""
        alpha, beta = self.multipliers()
        bonus = -alpha * beta * rep.terms["kl"]
        if self.use_nce:
            bonus = bonus + alpha * rep.terms["nce"]
        return bonus

    def shaped_reward(self, batch: Batch, rep: Representation) -> torch.Tensor:
        # Eq. B11: r* = 0.1 (r - alpha beta KL + alpha NCE), a constant of the critic loss.
        return self.cfg.reward_scale * (batch.reward + self.information_bonus(rep).detach())

    def representation_loss(self, rep: Representation) -> torch.Tensor:
        # Eq. C5: + alpha beta KL - alpha NCE, trains encoder, model and score.
        return -self.information_bonus(rep).mean(-1)

    def dual_loss(self, rep: Representation) -> torch.Tensor:
        # Eq. C8: L(beta) = beta (-KL - I_n); beta rises while KL > -I_n.
        loss = self.log_beta.exp() * (-rep.terms["kl"].detach().mean(-1) - self.cfg.I_n)
        if self.use_nce:
            # Eq. C7: L(alpha) = alpha (NCE - I_m); alpha rises while NCE < I_m.
            nce = rep.terms["nce"].detach().mean(-1)
            loss = loss + self.log_alpha.exp() * (nce - self.cfg.I_m)
        return loss

    def dual_values(self) -> dict[str, torch.Tensor]:
        alpha, beta = self.multipliers()
        return {"alpha": alpha.squeeze(-1), "beta": beta.squeeze(-1)}
