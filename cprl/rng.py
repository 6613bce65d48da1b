"""One random stream per seed.

A K-seed vectorized run draws every random number (replay indices, reparameterization noise,
exploration) from K independent generators, one per seed, in the same order a single-seed run
would. That is what makes a vectorized seed identical to its separate run.
"""

from __future__ import annotations

import numpy as np
import torch


class SeedStreams:
    def __init__(self, seeds: list[int], device: torch.device, salt: int = 0):
        self.device = device
        self.generators = []
        for seed in seeds:
            g = torch.Generator(device=device)
            g.manual_seed(int(np.random.SeedSequence([seed, salt]).generate_state(1)[0]))
            self.generators.append(g)

    def normal(self, *shape: int) -> torch.Tensor:
        """[K, *shape] standard normals, slice k from seed k's stream."""
        if len(self.generators) == 1:
            return torch.randn(shape, generator=self.generators[0], device=self.device)[None]
        return torch.stack([torch.randn(shape, generator=g, device=self.device)
                            for g in self.generators])

    def integers(self, high: int, n: int) -> torch.Tensor:
        """[K, n] uniform integers in [0, high)."""
        if len(self.generators) == 1:
            return torch.randint(high, (n,), generator=self.generators[0],
                                 device=self.device)[None]
        return torch.stack([torch.randint(high, (n,), generator=g, device=self.device)
                            for g in self.generators])

    def state_dict(self) -> list[torch.Tensor]:
        return [g.get_state() for g in self.generators]

    def load_state_dict(self, states: list[torch.Tensor]) -> None:
        for g, s in zip(self.generators, states, strict=True):
            g.set_state(s)
