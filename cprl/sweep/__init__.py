"""`cprl-sweep`: run a YAML sweep (algos x envs x seeds x grid, or an Optuna search) as Ray
Tune trials. Every trial calls `cprl.train.train()` into its own folder under
`<storage>/<name>/`; see docs/sweeps.md.

Modules:
- `spec`: the sweep file (pydantic), its full validation and the trial expansion;
- `naming`: readable, unique, filesystem-safe trial names;
- `trainable`: the Ray Tune function trainable, a thin wrapper around `train()`;
- `runner`: Ray start-up, the Tuner, resume / restart;
- `progress`: the live view and the final summary table;
- `check`: `python -m cprl.sweep.check DIR`, a completeness check of a finished sweep;
- `cli`: the `cprl-sweep` command.
"""
