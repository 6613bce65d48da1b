"""`RoverEnv`: Gymnasium's `MujocoEnv` around rover.xml, rewarded for driving forward.

- Observation (9): chassis height z, pitch, mast angle (qpos without x and the wheel angles,
  which repeat every turn), then all 6 velocities (vx, vz, pitch rate, both wheels, mast).
- Action (3): motor torques of the rear wheel, the front wheel and the mast, in [-0.4, 0.4]
  N m (bounds other than +-1, as Humanoid's: the harness maps its [-1, 1] actions onto them).
- Reward: forward_reward_weight * vx - ctrl_cost_weight * |a|^2.
- Termination: the chassis pitches past max_pitch (it flipped); the time limit (200 steps of
  0.05 s, set at registration) truncates.

What the harness needs from a MuJoCo env, and this one gives: a `MujocoEnv` (so the energy
meter can step the physics substep by substep through `do_simulation`), actuators whose
force and velocity are power (motors on joints), and a root body, the first body below the
world body, whose x is the distance of the Cost of Transport.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.spaces import Box

XML = Path(__file__).with_name("rover.xml")
# Gymnasium's tracking camera settings (cprl-render reads distance and elevation).
CAMERA = {"trackbodyid": 1, "distance": 2.5, "elevation": -20.0}


class RoverEnv(MujocoEnv):
    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 20}

    def __init__(self, xml_file: str = str(XML), frame_skip: int = 5,
                 default_camera_config: dict | None = None, forward_reward_weight: float = 1.0,
                 ctrl_cost_weight: float = 0.1, reset_noise_scale: float = 0.05,
                 max_pitch: float = 1.0, **kwargs):
        self.forward_reward_weight = forward_reward_weight
        self.ctrl_cost_weight = ctrl_cost_weight
        self.reset_noise_scale = reset_noise_scale
        self.max_pitch = max_pitch
        observation_space = Box(-np.inf, np.inf, shape=(9,), dtype=np.float64)
        MujocoEnv.__init__(self, xml_file, frame_skip, observation_space,
                           default_camera_config=default_camera_config or CAMERA, **kwargs)
        # render_fps must be 1/dt; a frame_skip from env_kwargs changes dt.
        self.metadata = {**self.metadata, "render_fps": int(np.round(1.0 / self.dt))}

    def _get_obs(self) -> np.ndarray:
        qpos, qvel = self.data.qpos, self.data.qvel
        return np.concatenate([qpos[[1, 2, 5]], qvel]).astype(np.float64)

    def step(self, action):
        x_before = float(self.data.qpos[0])
        self.do_simulation(action, self.frame_skip)
        x_velocity = (float(self.data.qpos[0]) - x_before) / self.dt
        ctrl_cost = self.ctrl_cost_weight * float(np.square(action).sum())
        reward = self.forward_reward_weight * x_velocity - ctrl_cost
        terminated = bool(abs(self.data.qpos[2]) > self.max_pitch)
        info = {"x_velocity": x_velocity, "reward_ctrl": -ctrl_cost}
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), reward, terminated, False, info

    def reset_model(self) -> np.ndarray:
        noise = self.reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(-noise, noise, size=self.model.nq)
        qvel = self.init_qvel + noise * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        return self._get_obs()
