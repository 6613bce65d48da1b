"""A MuJoCo robot of your own in the harness: importing this package registers `Rover-v0`.

From the repository root (an id "module:EnvId" imports the module, which registers the id):

    cprl-train --algo cprl --env examples.custom_robot:Rover-v0 --steps 30000 --out runs/rover \\
        --set learning_starts=2000 --set eval_every=5000 --set eval_episodes=5
    cprl-eval runs/rover                      # the last evaluation again, from policy.pt
    cprl-render runs/rover --out rover.mp4    # episode 0 of the last evaluation, checked replay
    cprl-export runs/rover                    # -> runs/rover/policy.onnx, checked
    python examples/run_onnx.py runs/rover/policy.onnx

Your own robot: copy this folder, replace rover.xml and the observation and reward in
rover.py, and register your id here. See README.md beside this file.
"""

import gymnasium

ENV_ID = "Rover-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="examples.custom_robot.rover:RoverEnv",
                       max_episode_steps=200)
