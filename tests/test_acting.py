"""benchmarks/acting.py: the alternatives it times compute the trainer's action."""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import acting  # noqa: E402

from cprl.registry import get, make_config  # noqa: E402


@pytest.mark.parametrize("algo", ["sac", "cprl"])
def test_the_compiled_and_numpy_actors_give_the_eager_action(algo):
    cfg = make_config(algo, "Hopper-v5", 0, 1000, {"hidden_size": 32})
    agent = get(algo)(cfg, 11, 3, [0], torch.device("cpu"))
    actors = acting.Actors(agent)
    rng = np.random.default_rng(1)
    obs = rng.standard_normal((1, 4, 11)).astype(np.float32)
    latent = (rng.standard_normal((1, 4, agent.latent_noise_dim())).astype(np.float32)
              if agent.latent_noise_dim() else None)
    noise = rng.standard_normal((1, 4, 3)).astype(np.float32)
    diffs = acting.same_actions(actors, obs, latent, noise)
    assert diffs["compiled"] < 1e-5 and diffs["numpy"] < 1e-5
    # and the check can fail: other noise is another action
    assert np.abs(actors.numpy(obs, latent, noise + 1.0)
                  - actors.eager(torch.as_tensor(obs),
                                 None if latent is None else torch.as_tensor(latent),
                                 torch.as_tensor(noise)).numpy()).max() > 1e-3


def test_a_count_below_one_is_refused_by_name(capsys, tmp_path):
    out = tmp_path / "a.json"
    with pytest.raises(SystemExit) as exit_info:
        acting.main(["--calls", "0", "--json", str(out)])
    assert exit_info.value.code == 2
    assert "--calls: must be at least 1, got 0" in capsys.readouterr().err
    assert not out.exists()
