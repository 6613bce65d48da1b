"""The `env_kwargs` config key: gym.make's keyword arguments, read from --set JSON, YAML or
Python, checked against the env as far as Gymnasium allows (made, reset, one step), recorded
in config.json, a sweep grid key, and bad values in one line. Nothing here trains."""

from __future__ import annotations

import json

import pytest

from cprl.cli import main as train_main
from cprl.config import coerce_value, config_from_dict, parse_set_args
from cprl.errors import ConfigError
from cprl.registry import make_config
from cprl.sweep import spec


def test_set_json_is_read_checked_and_recorded():
    overrides = parse_set_args(['env_kwargs={"ctrl_cost_weight": 0.0, "healthy_reward": 2}'])
    cfg = make_config("sac", "Hopper-v5", 0, 100, overrides)
    assert cfg.env_kwargs == {"ctrl_cost_weight": 0.0, "healthy_reward": 2}
    data = json.loads(cfg.to_json())
    assert data["env_kwargs"] == cfg.env_kwargs and list(data)[5] == "env_kwargs"
    assert config_from_dict(data).env_kwargs == cfg.env_kwargs
    assert make_config("sac", "Hopper-v5", 0, 100).env_kwargs == {}  # the default
    assert make_config("sac", "Hopper-v5", 0, 100, {"env_kwargs": ""}).env_kwargs == {}


@pytest.mark.parametrize("value, words", [
    ("{bad", "must be a JSON object such as '{\"ctrl_cost_weight\": 0.0}'"),
    ("[1, 2]", "must be a mapping of keyword arguments"),
    ('{"render_mode": "human"}', "'render_mode' is set by the harness"),
    ('{"not a name": 1}', "keys must be keyword names"),
    ('{"ctrl_cost_weight": NaN}', "values must be JSON numbers"),
    ('{"ctrl_cost": 1}', "unexpected keyword argument 'ctrl_cost'"),
    ('{"ctrl_cost": 1}', "Hopper-v5 takes xml_file, frame_skip"),
    ('{"ctrl_cost_weight": "abc"}', "is made but fails to reset or step"),
    ('{"frame_skip": 0}', "fails: ZeroDivisionError"),
])
def test_bad_values_get_one_line_naming_the_key(value, words):
    with pytest.raises(ConfigError) as err:
        make_config("sac", "Hopper-v5", 0, 100, parse_set_args([f"env_kwargs={value}"]))
    text = str(err.value)
    assert err.value.field == "env_kwargs" and text.startswith("env_kwargs: ")
    assert words in text and "\n" not in text


def test_yaml_values_must_be_mappings():
    assert coerce_value("env_kwargs", {"ctrl_cost_weight": 0}) == {"ctrl_cost_weight": 0}
    with pytest.raises(ConfigError, match="must be a mapping"):
        coerce_value("env_kwargs", '{"ctrl_cost_weight": 0}')  # YAML text is not parsed


def test_cprl_train_refuses_bad_env_kwargs_and_writes_nothing(tmp_path, capsys):
    code = train_main(["--algo", "sac", "--env", "Hopper-v5", "--steps", "100", "--out",
                       str(tmp_path / "run"), "--set", 'env_kwargs={"ctrl_cost": 1}'])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("cprl-train: error: env_kwargs: ")
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_a_sweep_grid_over_env_kwargs():
    data = {"name": "kw", "algos": ["sac"], "envs": ["Hopper-v5"], "seeds": [0],
            "steps": 1000, "grid": {"env_kwargs": [{}, {"ctrl_cost_weight": 0.0}]}}
    trials = spec.validate(data).trials()
    assert [t.name for t in trials] == ["sac_Hopper-v5_s0_envkwargsnone",
                                        "sac_Hopper-v5_s0_envkwargsctrl_cost_weight-0.0"]
    assert [t.overrides["env_kwargs"] for t in trials] == [{}, {"ctrl_cost_weight": 0.0}]
    with pytest.raises(spec.SweepError, match=r"^grid.env_kwargs\[1\]: must be a mapping"):
        spec.validate({**data, "grid": {"env_kwargs": [{}, "ctrl_cost_weight=0"]}})


def test_a_sweep_checks_env_kwargs_against_gymnasium_at_load():
    """A keyword the env does not take is answered when the file is read, naming the field that
    set it, rather than in every trial once Ray has started."""
    data = {"name": "kw", "algos": ["sac"], "envs": ["Hopper-v5"], "seeds": [0], "steps": 1000}
    with pytest.raises(spec.SweepError, match=r"^config.env_kwargs: .*ctrl_cost_weight"):
        spec.validate({**data, "config": {"env_kwargs": {"ctrl_cost": 1.0}}})
    with pytest.raises(spec.SweepError, match=r"^grid.env_kwargs\[1\]: .*ctrl_cost_weight"):
        spec.validate({**data, "grid": {"env_kwargs": [{}, {"ctrl_cost": 1.0}]}})
    # In a part, against that part's own envs: Hopper takes the keyword, Swimmer does not.
    parts = {"name": "kw", "seeds": [0], "steps": 1000, "parts": [
        {"algos": ["sac"], "envs": ["Hopper-v5"],
         "grid": {"env_kwargs": [{"healthy_reward": 2.0}]}},
        {"algos": ["cprl"], "envs": ["Swimmer-v5"],
         "grid": {"env_kwargs": [{"healthy_reward": 2.0}]}}]}
    with pytest.raises(spec.SweepError, match=r"^parts\[1\]\.grid\.env_kwargs\[0\]: "):
        spec.validate(parts)
    parts["parts"][1]["grid"]["env_kwargs"] = [{"ctrl_cost_weight": 0.0}]
    assert len(spec.validate(parts).trials()) == 2
