"""non_infonce: the CPRL ablation without the InfoNCE bound (paper Fig. D6).

CPRL (`cprl.py`) with `use_nce = False`; everything else is CPRL's:

- KL_t = KL(f(.|s_t+1) || q(.|z_t, a_t)), CPRL's encoder and residual latent model.
- alpha is fixed to 1 (not a parameter), so the KL weight is beta alone:
  reward r*_t = 0.1 (r_t - beta KL_t); actor/encoder/model loss + beta mean KL_t.
- Dual (Eq. C8): L(beta) = beta (-mean KL - I_n), beta rises while KL > -I_n.
- No InfoNCE term, no score W, no alpha dual, so `I_m` is not read.

The train log's `alpha` column holds the fixed 1, `beta` the dual, `kl` mean KL_t; `nce` is
empty. (Structurally this is RPC's objective with the constraint written as -KL >= I_n;
it differs from `rpc` by the constraint key and its default, 5 nats instead of 1.)
"""

from __future__ import annotations

from cprl.agents.cprl import CPRL


class NonInfoNCE(CPRL):
    name = "non_infonce"
    description = "CPRL without the InfoNCE term: alpha = 1, KL weight beta dual on I_n"
    method_keys = tuple(key for key in CPRL.method_keys if key != "I_m")
    logs = ("kl", "alpha", "beta")
    use_nce = False
