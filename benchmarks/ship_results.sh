#!/usr/bin/env bash
# Copy the finished trials of a sweep (and finished reference runs) into a results folder that
# is committed, without checkpoints, Ray state, TensorBoard events (tb/, a view of the CSVs),
# policy.pt or cprl-eval output: each finished seed group's run folders and its
# .groups/<group>/trial.json, so that the same cprl-sweep command skips them elsewhere.
#   benchmarks/ship_results.sh SWEEP_DIR DEST_DIR [REFERENCE_DIR]
#   benchmarks/ship_results.sh ../repro-run/results/repro results/repro ../sb3-run/results/repro
# PYTHON: the interpreter with this project installed (default: python); TRIM_ENVS: the tasks
# whose runs are trimmed (default "Ant-v5 Humanoid-v5"; empty: none).
set -euo pipefail
src=$1 dst=$2 ref=${3:-}
mkdir -p "$dst/.groups"
cp "$src/sweep.json" "$src/sweep.yaml" "$dst/"
finished() { python3 -c 'import json,sys; sys.exit(json.load(open(sys.argv[1])).get("status") != "finished")' "$1"; }
# Runs of these tasks keep the states of one episode only (benchmarks/trim_trajectories.py;
# results/README.md): a Humanoid-v5 or Ant-v5 file is mostly observations.
trim_envs=" ${TRIM_ENVS-Ant-v5 Humanoid-v5} "
env_of() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["env"])' "$1/config.json"; }
copy_run() {
  mkdir -p "$2" && (cd "$1" && tar --exclude=checkpoint --exclude=.lock --exclude=./tb --exclude=./policy.pt --exclude=./eval -cf - .) | (cd "$2" && tar -xf -)
  if [ -f "$2/trajectories.npz" ] && [[ $trim_envs == *" $(env_of "$2") "* ]]; then
    "${PYTHON:-python}" "$(dirname "$0")/trim_trajectories.py" "$2"
  fi
}
for trial in "$src"/.groups/*/ "$src"/*/; do
  [ -f "$trial/trial.json" ] && finished "$trial/trial.json" || continue
  name=$(basename "$trial")
  if [ "$(basename "$(dirname "$trial")")" = .groups ]; then
    mkdir -p "$dst/.groups/$name" && cp "$trial/trial.json" "$dst/.groups/$name/"
    for run in $(python3 -c 'import json,sys; print(" ".join(json.load(open(sys.argv[1]))["run_dirs"]))' "$trial/trial.json"); do
      copy_run "$src/$run" "$dst/$run"
    done
  else
    copy_run "$trial" "$dst/$name"
  fi
  echo "shipped $name"
done
if [ -n "$ref" ]; then  # reference runs are renamed into place only when finished
  for run in "$ref"/*/; do
    [ -f "$run/config.json" ] && copy_run "$run" "$dst/$(basename "$run")" && echo "shipped $(basename "$run")"
  done
fi
