"""LeanAdam against torch.optim.Adam: the same parameters after every step."""

import pytest
import torch
from torch import nn

from cprl.optim import LeanAdam


def _params(seed):
    g = torch.Generator().manual_seed(seed)
    return [nn.Parameter(torch.randn(3, 4, generator=g)), nn.Parameter(torch.randn(5, generator=g)),
            nn.Parameter(torch.randn(2, 2, generator=g))]


def test_lean_adam_matches_torch_adam_step_for_step():
    ours, ref = _params(0), _params(0)
    # Two groups share lr 1e-2 (merged into one kernel call), one has its own.
    lean = LeanAdam([([ours[0]], 1e-2), ([ours[1]], 1e-2), ([ours[2]], 3e-3)])
    torch_adam = torch.optim.Adam([{"params": ref[:2], "lr": 1e-2},
                                   {"params": ref[2:], "lr": 3e-3}])
    assert len(lean.groups) == 2
    g = torch.Generator().manual_seed(1)
    for step in range(6):
        grads = [torch.randn(p.shape, generator=g) for p in ours]
        for i, (a, b, grad) in enumerate(zip(ours, ref, grads, strict=True)):
            # Parameter 1 has no gradient on step 2: both optimizers must skip it.
            a.grad = None if (step == 2 and i == 1) else grad.clone()
            b.grad = None if (step == 2 and i == 1) else grad.clone()
        lean.step()
        torch_adam.step()
        for a, b in zip(ours, ref, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def test_lean_adam_state_round_trip_continues_identically():
    a_params, b_params = _params(0), _params(0)
    a, b = LeanAdam([(a_params, 1e-2)]), LeanAdam([(b_params, 1e-2)])
    for p, q in zip(a_params, b_params, strict=True):
        p.grad = torch.ones_like(p)
        q.grad = torch.ones_like(q)
    a.step()
    b.step()
    state = a.state_dict()
    c_params = [nn.Parameter(p.detach().clone()) for p in a_params]
    c = LeanAdam([(c_params, 1e-2)])
    c.load_state_dict(state)
    for p, q in zip(c_params, b_params, strict=True):
        p.grad = torch.full_like(p, -2.0)
        q.grad = torch.full_like(q, -2.0)
    c.step()
    b.step()
    for p, q in zip(c_params, b_params, strict=True):
        torch.testing.assert_close(p, q)
    assert c.groups[0]["step"][0].item() == 2.0


def test_foreign_optimizer_state_is_refused_clearly():
    params = _params(0)
    lean = LeanAdam([(params, 1e-2)])
    torch_state = torch.optim.Adam(params).state_dict()  # e.g. an older checkpoint
    with pytest.raises(ValueError, match="start the run afresh"):
        lean.load_state_dict(torch_state)
