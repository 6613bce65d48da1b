"""Trim a shipped run's trajectories.npz to what the report, cprl-render and cprl-export need
on tasks with large observations (issue 27: results/ stays <= 80 MB).

Kept for every episode: seeds, energy, distance, ep{i}_actions and ep{i}_rewards (Fig. D4, the
periodicity, CoT, bzip2 from eval.csv). Kept for one episode only: ep{m}_states, where m is the
episode of lower-median return, the one the report's gait animation replays
(analysis.video.median_index) and `cprl-render RUN --episode m` draws. The other episodes'
states (94% of a Humanoid-v5 file) are dropped; `cprl-render --episode i` on one of them says
"no ep{i}_states". The file is rewritten atomically with np.savez_compressed (np.load reads it
as before); running the tool again changes nothing.

    python benchmarks/trim_trajectories.py RUN_DIR [RUN_DIR ...]
"""
from __future__ import annotations

import io
import sys
from pathlib import Path

import numpy as np

from analysis.video import median_index
from cprl.logger import write_atomic
from cprl.render import episode_returns


def trim(run_dir: Path) -> tuple[int, int, int]:
    """Trim RUN_DIR/trajectories.npz; (bytes before, bytes after, the episode keeping states)."""
    path = Path(run_dir) / "trajectories.npz"
    if not path.is_file():
        raise SystemExit(f"trim_trajectories: {path}: no such file; nothing written")
    before = path.stat().st_size
    keep = median_index(list(episode_returns(path)))
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files
                  if not (k.endswith("_states") and k != f"ep{keep}_states")}
    if f"ep{keep}_states" not in arrays:
        raise SystemExit(f"trim_trajectories: {path}: the median episode {keep} has no states "
                         "left (trimmed by another rule?); nothing written")
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_atomic(path, buf.getvalue())
    return before, path.stat().st_size, keep


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__.strip().splitlines()[-1].strip(), file=sys.stderr)
        return 2
    for run in argv:
        before, after, keep = trim(Path(run))
        print(f"{run}: {before / 1e6:.2f} MB -> {after / 1e6:.2f} MB (states kept: episode "
              f"{keep})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
