"""Write provenance.json, afterwards, for the runs of results/repro/ (issue 18).

Those runs predate provenance.json. This builds each file from what is known and says so:
every entry is marked `"recorded": "afterwards"`, and what was never recorded is null.

- Code: the sweep trials ran from a clone at 17b1914, the SB3 reference runs from one at
  bf6b40f (docs/results.md, "What was run"). Whether those trees were dirty was not recorded.
- Versions: torch 2.13.0+cpu, Gymnasium 1.4.0, MuJoCo 4.1.0 and, for SB3, 2.9.2
  (docs/results.md; the SB3 config.json files). Python, NumPy and Ray were not recorded.
- CPU: sessions 1 to 4 (2026-12-16) ran on a 2-core Xeon at 2.0 GHz, session 5 (from
  2026-12-17 00:00) on a 2-core AMD EPYC (docs/results.md, "Measured cost"); the model
  strings were not recorded.
- Attempts: a sweep trial's come from its seed group's trial.json (start time; the start step
  is one evaluation interval before the attempt's first evaluation), from its last start at
  step 0 on, as `cprl.train` writes the file at run time. A reference run restarts
  from step 0, so it has one attempt; its start time was not recorded.

    python benchmarks/backfill_provenance.py results/repro
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SWEEP_COMMIT = "17b19142f5b825a296c35ddec67c02a0e14b6760"  # 17b1914
SB3_COMMIT = "bf6b40f2cc9c38d04e16f2391614bc407aa46302"  # bf6b40f
SESSION_5_START = "2026-12-17T00:00:00"  # the first session on the AMD EPYC machine
SB3_SESSION_5 = {("Hopper-v5", 1), ("Hopper-v5", 2), ("HalfCheetah-v5", 2)}
XEON = "Xeon at 2.0 GHz, 2 cores (model string not recorded)"
EPYC = "AMD EPYC, 2 cores (model string not recorded)"


def versions(sb3: str | None = None) -> dict:
    out = {"python": None, "torch": "2.13.0+cpu", "numpy": None, "gymnasium": "1.4.0",
           "mujoco": "4.1.0", "ray": None}
    if sb3 is not None:
        out["stable-baselines3"] = sb3
    return out


def entry(commit: str, start_time: str | None, start_step: int | None, cpu: str,
          threads: int, sb3: str | None = None) -> dict:
    return {"recorded": "afterwards",
            "source": "docs/results.md and trial.json; null: not recorded",
            "start_time": start_time, "start_step": start_step,
            "code": {"git_commit": commit, "git_dirty": None}, "versions": versions(sb3),
            "cpu_model": cpu, "threads": threads, "device": "cpu"}


def main(argv: list[str]) -> int:
    sweep_dir = Path(argv[0]) if argv else Path("results/repro")
    written = 0
    for record_path in sorted((sweep_dir / ".groups").glob("*/trial.json")):
        record = json.loads(record_path.read_text())
        for run in record["run_dirs"]:
            config = json.loads((sweep_dir / run / "config.json").read_text())
            every = int(config["eval_every"])
            attempts = []
            for a in record["attempts"]:
                first = a.get("first_eval_step")
                cpu = EPYC if a["started"] >= SESSION_5_START else XEON
                attempts.append(entry(SWEEP_COMMIT, a["started"],
                                      None if first is None else int(first) - every, cpu,
                                      int(config["threads"])))
            # As at run time: a start from step 0 begins the file anew (what came before it
            # left nothing in the folder).
            fresh = [i for i, a in enumerate(attempts) if a["start_step"] == 0]
            write(sweep_dir / run, attempts[fresh[-1]:] if fresh else attempts)
            written += 1
    for config_path in sorted(sweep_dir.glob("*/config.json")):
        config = json.loads(config_path.read_text())
        if config.get("reference") is not True:
            continue
        cpu = EPYC if (config["env"], config["seed"]) in SB3_SESSION_5 else XEON
        write(config_path.parent, [entry(SB3_COMMIT, None, 0, cpu, int(config["threads"]),
                                         sb3=config["sb3_version"])])
        written += 1
    print(f"backfill_provenance: {written} provenance.json files in {sweep_dir}")
    return 0


def write(run_dir: Path, attempts: list[dict]) -> None:
    (run_dir / "provenance.json").write_text(json.dumps({"schema": 1, "attempts": attempts},
                                                        indent=2) + "\n")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
