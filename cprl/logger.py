"""Append-only CSV logs with a fixed header, safe to resume.

Rows are flushed as written. On resume, rows past the checkpoint's step (and a half-written
last line after a SIGKILL) are dropped, since the resumed run writes them again.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

EVAL_COLUMNS = ("step", "return_mean", "return_std", "length_mean", "cot_mean", "cot_se",
                "bz2_bytes", "bz2_action_bytes", "bz2_bytes_per_step", "bz2_action_bytes_per_step")
TRAIN_COLUMNS = ("step", "critic_loss", "actor_loss", "kl", "nce", "alpha", "beta",
                 "entropy_coef", "sps")


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


class CsvLog:
    def __init__(self, path: Path, columns: tuple[str, ...]):
        self.path, self.columns = Path(path), columns
        self._file = None

    def start(self) -> None:
        """A fresh file with only the header."""
        write_atomic(self.path, ",".join(self.columns) + "\n")

    def resume(self, last_step: int) -> int:
        """Keep the rows with step <= last_step; return how many rows were kept."""
        kept: list[str] = []
        if self.path.exists():
            with open(self.path, newline="") as f:
                reader = csv.reader(f)
                header = next(reader, None)
                if header is not None and tuple(header) != self.columns:
                    raise RuntimeError(f"{self.path}: unexpected header {header}")
                for row in reader:
                    if len(row) != len(self.columns):
                        break  # a half-written line from a kill: rewritten by the resumed run
                    try:
                        step = int(row[0])
                    except ValueError:
                        break
                    if step > last_step:
                        break
                    kept.append(",".join(row))
        write_atomic(self.path, "".join(line + "\n" for line in
                                        [",".join(self.columns), *kept]))
        return len(kept)

    def write(self, row: dict) -> None:
        if self._file is None:
            self._file = open(self.path, "a", newline="")
        self._file.write(",".join(_cell(row.get(c)) for c in self.columns) + "\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def write_atomic(path: Path, text: str | bytes) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    mode = "wb" if isinstance(text, bytes) else "w"
    with open(tmp, mode) as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
