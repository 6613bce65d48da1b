"""`python -m cprl.sweep.check RESULTS/NAME`: is every trial of a sweep finished and complete?

It re-expands the sweep from the folder's own copy of its file (`sweep.yaml`) and checks, for
every trial and every seed's run folder:

- trial.json says finished (a search trial that ASHA stopped early may say stopped);
- the train checkpoint exists, or the trial is finished: results shipped in a repository
  leave their checkpoints out (a note says so; trial.json and eval.csv prove completion);
- config.json is readable and names the trial's algo, env, seed and steps;
- eval.csv has the SPEC header and exactly one row per evaluation step
  (eval_every, 2 eval_every, ..., steps): nothing lost, nothing written twice;
- train.csv has the SPEC header, strictly increasing steps, and ends at `steps`
  (when training updates started at all);
- trajectories.npz loads and holds the last evaluation's reset seeds.

Folders of reference runs (config.json `"reference": true`, written by
benchmarks/sb3_reference.py) are not sweep trials: they are named as such and their files are
checked against their own config.json.

Exit status 0 when all is well, 1 when anything is missing (each problem on its own line),
2 when the folder is not a sweep folder.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from cprl.logger import EVAL_COLUMNS, TRAIN_COLUMNS


def expected_eval_steps(steps: int, every: int) -> list[int]:
    out = list(range(every, steps + 1, every))
    if not out or out[-1] != steps:
        out.append(steps)
    return out


def _csv_steps(path: Path, columns: tuple[str, ...], problems: list[str]) -> list[int] | None:
    if not path.exists():
        problems.append(f"{path}: missing")
        return None
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows or tuple(rows[0]) != columns:
        problems.append(f"{path}: header is {rows[0] if rows else 'missing'}, not "
                        f"{','.join(columns)}")
        return None
    steps = []
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(columns):
            problems.append(f"{path}: line {i} has {len(row)} cells, not {len(columns)}")
            return None
        try:
            steps.append(int(row[0]))
        except ValueError:
            problems.append(f"{path}: line {i} has step {row[0]!r}")
            return None
    if any(b <= a for a, b in zip(steps, steps[1:], strict=False)):
        problems.append(f"{path}: steps are not strictly increasing (a row lost or written "
                        f"twice): {steps}")
    return steps


def check_run(run_dir: Path, algo: str, env: str, seed: int, steps: int,
              final_step: int | None = None) -> list[str]:
    """Problems of one run folder; final_step: the last step (steps unless stopped early)."""
    problems: list[str] = []
    final = steps if final_step is None else final_step
    if not run_dir.is_dir():
        return [f"{run_dir}: missing run folder"]
    try:
        config = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError) as err:
        return [f"{run_dir / 'config.json'}: unreadable ({err})"]
    for key, value in (("algo", algo), ("env", env), ("seed", seed), ("steps", steps)):
        if config.get(key) != value:
            problems.append(f"{run_dir / 'config.json'}: {key} is {config.get(key)!r}, "
                            f"expected {value!r}")
    every = int(config.get("eval_every", 0)) or steps
    evals = _csv_steps(run_dir / "eval.csv", EVAL_COLUMNS, problems)
    if evals is not None:
        want = [s for s in expected_eval_steps(steps, every) if s <= final]
        if evals != want:
            missing = sorted(set(want) - set(evals))
            extra = sorted(set(evals) - set(want))
            problems.append(f"{run_dir / 'eval.csv'}: eval steps {evals}, expected {want}"
                            + (f" (missing {missing})" if missing else "")
                            + (f" (unexpected {extra})" if extra else ""))
    trains = _csv_steps(run_dir / "train.csv", TRAIN_COLUMNS, problems)
    learning_starts = int(config.get("learning_starts", 0))
    if trains is not None and final > learning_starts and final == steps:
        if not trains or trains[-1] != steps:
            problems.append(f"{run_dir / 'train.csv'}: last step "
                            f"{trains[-1] if trains else None}, expected {steps}")
    problems += check_provenance(run_dir)
    npz = run_dir / "trajectories.npz"
    try:
        import numpy as np

        with np.load(npz) as data:
            if "seeds" not in data.files:
                problems.append(f"{npz}: no 'seeds' array")
    except (OSError, ValueError) as err:
        problems.append(f"{npz}: unreadable ({err})")
    return problems


def check_provenance(run_dir: Path) -> list[str]:
    """provenance.json (SPEC section 7): present, readable, and each attempt names the code,
    the versions, the CPU, the threads, the device and the start time."""
    from cprl import provenance

    path = run_dir / provenance.FILE
    try:
        data = provenance.read(run_dir)
    except provenance.ProvenanceError as err:
        return [str(err)]
    if data is None:
        return [f"{path}: missing (what made this run?)"]
    if not data["attempts"]:
        return [f"{path}: no attempts"]
    problems = []
    for i, entry in enumerate(data["attempts"]):
        if not isinstance(entry, dict):
            problems.append(f"{path}: attempts[{i}] is not a mapping")
            continue
        missing = [k for k in provenance.ENTRY_KEYS if k not in entry]
        if missing:
            problems.append(f"{path}: attempts[{i}] lacks {', '.join(missing)}")
        code = entry.get("code") or {}
        if not (code.get("git_commit") or code.get("package_version")):
            problems.append(f"{path}: attempts[{i}] names no git commit or package version")
        versions = entry.get("versions") or {}
        absent = [k for k in ("python", *provenance.PACKAGES) if k not in versions]
        if absent:
            problems.append(f"{path}: attempts[{i}] lacks the versions of {', '.join(absent)}")
    return problems


def reference_runs(sweep_dir: Path) -> list[tuple[Path, dict]]:
    """Run folders of reference implementations beside the trials (config "reference")."""
    out = []
    for child in sorted(sweep_dir.iterdir()):
        path = child / "config.json"
        if child.is_dir() and not child.name.startswith(".") and path.is_file():
            try:
                config = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            if config.get("reference") is True:
                out.append((child, config))
    return out


def check_sweep(sweep_dir: Path, notes: list[str] | None = None
                ) -> tuple[list[str], int, int]:
    """(problems, trials checked, runs checked); `notes` collects what is fine but worth
    saying (reference runs, checkpoints left out of shipped results)."""
    notes = [] if notes is None else notes
    from cprl.sweep import spec
    from cprl.sweep.progress import scan
    from cprl.sweep.trainable import read_record

    source = sweep_dir / "sweep.yaml"
    if not source.exists():
        raise FileNotFoundError(f"{sweep_dir}: no sweep.yaml; is this a cprl-sweep results "
                                f"folder (<storage>/<name>)?")
    data = spec.parse_yaml(source.read_text())
    data["storage"] = str(sweep_dir.resolve().parent)
    if data.get("name") != sweep_dir.name:
        raise FileNotFoundError(f"{sweep_dir}: sweep.yaml names sweep {data.get('name')!r}")
    sweep = spec.validate(data)
    problems: list[str] = []
    n_runs = 0
    if sweep.search is None:
        trials = sweep.trials()
        for trial in trials:
            trial_dir = trial.trial_dir(sweep.sweep_dir)
            record = read_record(trial_dir)
            if record is None:
                problems.append(f"{trial.name}: no trial.json (never started)")
            elif record.get("status") != "finished":
                problems.append(f"{trial.name}: status {record.get('status')!r}, not finished")
            if not (trial_dir / "checkpoint" / "state.pt").exists():
                if record is not None and record.get("status") == "finished":
                    notes.append(f"{trial.name}: finished, checkpoint not present "
                                 "(shipped without it)")
                else:
                    problems.append(f"{trial_dir / 'checkpoint' / 'state.pt'}: missing")
            for run_dir, seed in zip(trial.run_dirs(sweep.sweep_dir), trial.seeds, strict=True):
                problems += check_run(run_dir, trial.algo, trial.env, seed, sweep.steps)
                n_runs += 1
        for run_dir, config in reference_runs(sweep.sweep_dir):
            found = check_run(run_dir, config.get("algo"), config.get("env"),
                              config.get("seed"), config.get("steps"))
            problems += found
            notes.append(f"{run_dir.name}: reference run ({config.get('algo')}), not a sweep "
                         f"trial; " + ("its files are complete" if not found else
                                       "its files have problems (above)"))
        return problems, len(trials), n_runs
    found = scan(sweep.sweep_dir)
    s = sweep.search
    if len(found) != s.num_samples:
        problems.append(f"{sweep.name}: {len(found)} search trials, expected {s.num_samples}")
    for trial_dir in found:
        record = read_record(trial_dir) or {}
        status = record.get("status")
        if status not in ("finished", "stopped"):
            problems.append(f"{trial_dir.name}: status {status!r}, not finished")
        final = sweep.steps if status == "finished" else record.get("last_step")
        for run, seed in zip(record.get("run_dirs", []), record.get("seeds", []), strict=False):
            problems += check_run(sweep.sweep_dir / run, sweep.algos[0], sweep.envs[0], seed,
                                  sweep.steps, final)
            n_runs += 1
    return problems, len(found), n_runs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cprl.sweep.check",
                                description="Check that every trial of a sweep finished and "
                                            "wrote its files.")
    p.add_argument("sweep_dir", nargs="+", help="results folder of a sweep: <storage>/<name>")
    args = p.parse_args(argv)
    status = 0
    for folder in args.sweep_dir:
        notes: list[str] = []
        try:
            problems, n_trials, n_runs = check_sweep(Path(folder), notes)
        except Exception as err:  # noqa: BLE001 - a bad folder is one line, exit 2
            print(f"check: error: {' '.join(str(err).split())}", file=sys.stderr)
            status = max(status, 2)
            continue
        for note in notes:
            print(f"check: note: {note}")
        for problem in problems:
            print(f"check: {problem}", file=sys.stderr)
        if problems:
            print(f"check: {folder}: {len(problems)} problem(s) in {n_trials} trials",
                  file=sys.stderr)
            status = max(status, 1)
        else:
            print(f"check: {folder}: OK, {n_trials} trials and {n_runs} runs complete")
    return status


if __name__ == "__main__":
    sys.exit(main())
