"""Adam with one fused kernel call per learning rate.

`torch.optim.Adam(fused=True)` runs the same kernel (`torch._fused_adam_`), but around it
spends about as long again in Python bookkeeping (hooks, grouping tensors by device and dtype,
a kernel call per parameter group). At SAC's sizes that is several percent of an update. This
class keeps its tensor lists ready, merges groups that share a learning rate, and calls the
kernel directly. The update is Adam's (Kingma & Ba 2015), bias-corrected, no weight decay; the
tests check it step for step against `torch.optim.Adam`.
"""

from __future__ import annotations

import torch
from torch import nn


class LeanAdam:
    def __init__(self, groups: list[tuple[list[nn.Parameter], float]],
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        by_lr: dict[float, list[nn.Parameter]] = {}
        for params, lr in groups:
            by_lr.setdefault(float(lr), []).extend(params)
        self.betas, self.eps = betas, eps
        self.groups = []
        for lr, params in by_lr.items():
            device = params[0].device if params else torch.device("cpu")
            # Fused Adam reads one float32 step count per parameter; they are views of one
            # tensor, so a step increments them all with one op.
            step_counts = torch.zeros(len(params), dtype=torch.float32, device=device)
            self.groups.append({
                "lr": lr, "params": params,
                "exp_avg": [torch.zeros_like(p) for p in params],
                "exp_avg_sq": [torch.zeros_like(p) for p in params],
                "step_counts": step_counts, "step": list(step_counts.unbind()),
            })

    def zero_grad(self) -> None:
        for group in self.groups:
            for p in group["params"]:
                p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        beta1, beta2 = self.betas
        for group in self.groups:
            # Parameters without a gradient this step are skipped, as torch.optim does.
            live = [i for i, p in enumerate(group["params"]) if p.grad is not None]
            if not live:
                continue
            params = [group["params"][i] for i in live]
            steps = [group["step"][i] for i in live]
            if len(live) == len(group["params"]):
                group["step_counts"].add_(1.0)
            else:
                torch._foreach_add_(steps, 1.0)
            torch._fused_adam_(
                params, [p.grad for p in params], [group["exp_avg"][i] for i in live],
                [group["exp_avg_sq"][i] for i in live], [], steps, lr=group["lr"],
                beta1=beta1, beta2=beta2, weight_decay=0.0, eps=self.eps, amsgrad=False,
                maximize=False)

    def state_dict(self) -> dict:
        return {"groups": [{k: [t.clone() for t in g[k]] for k in ("exp_avg", "exp_avg_sq",
                                                                  "step")}
                           for g in self.groups]}

    def load_state_dict(self, state: dict) -> None:
        if "groups" not in state or len(state["groups"]) != len(self.groups):
            raise ValueError("the checkpoint's optimizer state does not match this agent's "
                             "(a checkpoint from an older version of the harness?); "
                             "start the run afresh")
        with torch.no_grad():
            for group, saved in zip(self.groups, state["groups"], strict=True):
                for key in ("exp_avg", "exp_avg_sq", "step"):
                    for t, s in zip(group[key], saved[key], strict=True):
                        t.copy_(s)
