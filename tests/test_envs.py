"""EnergyMeter against a hand-integrated rollout, bit-identical dynamics, x_root, id checks."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from cprl.config import ConfigError
from cprl.envs import EnergyMeter, check_env_id, is_mujoco, make_env
from cprl.metrics import episode_distance

SEED = 3


def _actions(env: gym.Env, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    return [rng.uniform(low, high).astype(np.float32) for _ in range(n)]


def _motor_power(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """sum_i |F_i * v_i| for joint-driven motors, written out from the model's parameters.

    Independent of MuJoCo's actuator pipeline: F = gain * clamp(ctrl), clamped to the force
    range, and v = gear * qvel of the driven joint, read from the state before a substep.
    """
    total = 0.0
    for i in range(model.nu):
        assert model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        assert model.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_NONE
        assert model.actuator_gaintype[i] == mujoco.mjtGain.mjGAIN_FIXED
        assert model.actuator_biastype[i] == mujoco.mjtBias.mjBIAS_NONE
        ctrl = data.ctrl[i]
        if model.actuator_ctrllimited[i]:
            ctrl = np.clip(ctrl, *model.actuator_ctrlrange[i])
        force = model.actuator_gainprm[i, 0] * ctrl
        if model.actuator_forcelimited[i]:
            force = np.clip(force, *model.actuator_forcerange[i])
        dof = model.jnt_dofadr[model.actuator_trnid[i, 0]]
        velocity = model.actuator_gear[i, 0] * data.qvel[dof]
        total += abs(force * velocity)
    return total


def _hand_rollout(env_id: str, actions):
    """Replays the seeded reset and `actions` on a fresh model from the env's XML.

    Returns per-step substep energies, per-step once-per-control-step energies, final qpos.
    """
    ref = gym.make(env_id)
    ref.reset(seed=SEED)  # only for the seeded initial state
    base = ref.unwrapped
    model = mujoco.MjModel.from_xml_path(base.fullpath)
    data = mujoco.MjData(model)
    data.qpos[:] = base.data.qpos
    data.qvel[:] = base.data.qvel
    mujoco.mj_forward(model, data)
    dt, n_frames = model.opt.timestep, base.frame_skip
    ref.close()

    per_substep, per_control = [], []
    for action in actions:
        data.ctrl[:] = action
        energy, first = 0.0, None
        for _ in range(n_frames):
            power = _motor_power(model, data)  # at the start of this substep
            first = power if first is None else first
            energy += power * dt
            mujoco.mj_step(model, data)
        per_substep.append(energy)
        per_control.append(first * n_frames * dt)
    return np.array(per_substep), np.array(per_control), data.qpos.copy()


@pytest.mark.parametrize("env_id", ["Hopper-v5", "HalfCheetah-v5"])  # RK4 and Euler
def test_energy_matches_hand_integration_per_substep(env_id):
    env = make_env(env_id)
    assert isinstance(env, EnergyMeter)
    env.reset(seed=SEED)
    used, metered = [], []
    for action in _actions(env, 60):
        _, _, terminated, truncated, info = env.step(action)
        used.append(action)
        metered.append(info["energy"])
        assert isinstance(info["energy"], float)
        if terminated or truncated:
            break
    assert len(used) >= 10

    per_substep, per_control, qpos = _hand_rollout(env_id, used)
    np.testing.assert_allclose(metered, per_substep, rtol=1e-9, atol=0)
    assert np.array_equal(qpos, env.unwrapped.data.qpos)  # the replay followed the same path
    # Sampling power once per control step misses how the velocity moves within it.
    total = per_substep.sum()
    assert total > 0
    assert abs(per_control.sum() - total) / total > 0.005  # here: -1.4% and -0.9%
    env.close()


@pytest.mark.parametrize("env_id", ["Hopper-v5", "HalfCheetah-v5", "Ant-v5"])
def test_metered_dynamics_are_bit_identical(env_id):
    metered, plain = make_env(env_id), gym.make(env_id)
    actions = _actions(plain, 40, seed=1)
    for seed in (0, 1):
        obs_m, _ = metered.reset(seed=seed)
        obs_p, _ = plain.reset(seed=seed)
        assert np.array_equal(obs_m, obs_p)
        for action in actions:
            obs_m, rew_m, term_m, trunc_m, _ = metered.step(action)
            obs_p, rew_p, term_p, trunc_p, _ = plain.step(action)
            assert np.array_equal(obs_m, obs_p)
            assert (rew_m, term_m, trunc_m) == (rew_p, term_p, trunc_p)
            if term_p or trunc_p:
                break
    metered.close()
    plain.close()


def _root_x_from_qpos(model, qpos, root):
    scratch = mujoco.MjData(model)
    scratch.qpos[:] = qpos
    mujoco.mj_kinematics(model, scratch)
    return scratch.xpos[root, 0]


def test_x_root_is_the_root_body_and_gives_the_distance():
    env = make_env("Hopper-v5")
    model, data = env.unwrapped.model, env.unwrapped.data
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso")
    assert model.body_parentid[root] == 0

    _, info = env.reset(seed=SEED)
    x0, xpos0 = info["x_root"], info["x_position"]
    assert x0 == data.xpos[root, 0]  # reset ends with mj_forward, so xpos is current
    for action in _actions(env, 30, seed=2):
        _, _, terminated, _, info = env.step(action)
        assert isinstance(info["x_root"], float)
        assert info["x_root"] == _root_x_from_qpos(model, data.qpos, root)
        # Hopper's torso sits on the rootx slide joint: its x is qpos[0].
        assert info["x_root"] == pytest.approx(data.qpos[0], abs=1e-12)
        if terminated:
            break
    distance = episode_distance(x0, info["x_root"])
    assert distance == pytest.approx(info["x_position"] - xpos0, abs=1e-12)
    assert distance != 0.0
    env.close()


def test_x_root_of_a_free_floating_root():
    env = make_env("Ant-v5")
    model, data = env.unwrapped.model, env.unwrapped.data
    _, info = env.reset(seed=SEED)
    assert info["x_root"] == pytest.approx(data.qpos[0], abs=1e-12)
    for action in _actions(env, 5):
        _, _, _, _, info = env.step(action)
        assert info["x_root"] == pytest.approx(data.qpos[0], abs=1e-12)  # free joint: x first
    assert model.body_parentid[1] == 0
    env.close()


def test_pendulum_is_not_metered():
    env = make_env("Pendulum-v1")
    assert not is_mujoco(env)
    assert not isinstance(env, EnergyMeter)
    _, info = env.reset(seed=0)
    assert "x_root" not in info
    for action in _actions(env, 3):
        obs, _, _, _, info = env.step(action)
        assert obs.shape == env.observation_space.shape
        assert "energy" not in info
    env.close()


def test_mujoco_envs_are_metered():
    env = make_env("InvertedPendulum-v5")
    assert is_mujoco(env) and isinstance(env, EnergyMeter)
    env.close()


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Pendulum-v1", "InvertedPendulum-v5"])
def test_check_env_id_accepts_box_tasks(env_id):
    check_env_id(env_id)


@pytest.mark.parametrize(
    "env_id, expected",
    [
        ("Hopper-v99", "Hopper-v5"),  # suggests the close match
        ("NoSuchEnv-v0", "NoSuchEnv-v0"),
        ("CartPole-v1", "Discrete"),  # names the space type
        ("Hopper-v2", "Hopper-v2"),  # registered, but gym.make needs mujoco-py
    ],
)
def test_check_env_id_errors_are_one_line(env_id, expected):
    with pytest.raises(ConfigError) as caught:
        check_env_id(env_id)
    message = str(caught.value)
    assert message.startswith("env:")
    assert "\n" not in message
    assert expected in message
    assert caught.value.field == "env"


def test_rk4_meter_keeps_the_whole_mj_step_when_forward_inverse_comparison_is_on():
    """With mjENBL_FWDINV mj_step does more than its split parts, so the meter keeps it: the
    dynamics stay bit-identical to the plain env, and the energy equals the split path's."""
    flag = mujoco.mjtEnableBit.mjENBL_FWDINV
    plain, compared = gym.make("Hopper-v5"), gym.make("Hopper-v5")
    plain.unwrapped.model.opt.enableflags |= flag
    compared.unwrapped.model.opt.enableflags |= flag
    compared = EnergyMeter(compared)
    split = make_env("Hopper-v5")
    assert not compared._split_rk4 and split._split_rk4
    for env in (plain, compared, split):
        env.reset(seed=SEED)
    for action in _actions(plain, 30, seed=4):
        obs_p, *_ = plain.step(action)
        obs_c, _, terminated, _, info_c = compared.step(action)
        _, _, _, _, info_s = split.step(action)
        assert np.array_equal(obs_p, obs_c)
        assert info_c["energy"] == pytest.approx(info_s["energy"], rel=1e-12)
        if terminated:
            break
    for env in (plain, compared, split):
        env.close()
