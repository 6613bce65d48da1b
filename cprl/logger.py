"""Append-only CSV logs with a fixed header, safe to resume, and their TensorBoard view.

Rows are flushed as written. On resume, rows past the checkpoint's step (and a half-written
last line after a SIGKILL) are dropped, since the resumed run writes them again.

A CsvLog given a `ScalarEvents` also writes each row as TensorBoard scalars into RUN_DIR/tb/
(`eval/return_mean`, `train/critic_loss`, ...: the file's name, then the column), with the
row's step as the step. The CSVs are the record and tb/ is only a view of them: a start empties
tb/, and a resume rebuilds it from the rows the CSVs kept, so a curve never has a point twice
or a point past the checkpoint.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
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


def _number(value) -> float | None:
    """A cell as TensorBoard gets it: None for an empty cell (None, NaN or '')."""
    if value is None or value == "":
        return None
    number = float(value)
    return None if math.isnan(number) else number


class ScalarEvents:
    """The TensorBoard event files of one run folder (RUN_DIR/tb/), shared by its CsvLogs.

    Nothing touches the disk until a CsvLog starts or resumes (so a finished run that returns
    at once keeps its events). The first `start()` in a process empties the folder; later ones
    (the run's other CSV) keep what is there."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self._writer = None
        self._emptied = False

    def start(self) -> None:
        if not self._emptied:
            shutil.rmtree(self.folder, ignore_errors=True)
            self._emptied = True
        self._open()

    def _open(self):
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter  # here: 0.3 s of imports

            self._writer = SummaryWriter(str(self.folder))
        return self._writer

    def write(self, prefix: str, row: dict, columns: tuple[str, ...], flush: bool = True) -> None:
        """One CSV row's cells as scalars `prefix/column` at the row's step; empty cells are
        left out. Flushed by default, so a live TensorBoard shows the row and a SIGKILL after
        it loses nothing that the CSV has."""
        writer = self._open()
        step = int(row["step"])
        for column in columns:
            value = _number(row.get(column)) if column != "step" else None
            if value is not None:
                writer.add_scalar(f"{prefix}/{column}", value, step)
        if flush:
            self.flush()

    def flush(self) -> None:
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class CsvLog:
    def __init__(self, path: Path, columns: tuple[str, ...], tb: ScalarEvents | None = None):
        self.path, self.columns, self.tb = Path(path), columns, tb
        self.prefix = self.path.stem  # eval.csv -> eval/<column>
        self._file = None

    def start(self) -> None:
        """A fresh file with only the header (and an empty tb/)."""
        write_atomic(self.path, ",".join(self.columns) + "\n")
        if self.tb is not None:
            self.tb.start()

    def resume(self, last_step: int) -> int:
        """Keep the rows with step <= last_step; return how many rows were kept. tb/ gets
        exactly the kept rows again (its events past last_step are gone with the folder)."""
        kept: list[list[str]] = []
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
                    kept.append(row)
        write_atomic(self.path, "".join(",".join(cells) + "\n" for cells in
                                        [list(self.columns), *kept]))
        if self.tb is not None:
            self.tb.start()
            for cells in kept:
                self.tb.write(self.prefix, dict(zip(self.columns, cells, strict=True)),
                              self.columns, flush=False)
            self.tb.flush()
        return len(kept)

    def write(self, row: dict) -> None:
        if self._file is None:
            self._file = open(self.path, "a", newline="")
        self._file.write(",".join(_cell(row.get(c)) for c in self.columns) + "\n")
        self._file.flush()
        if self.tb is not None:  # the same row, after the CSV has it
            self.tb.write(self.prefix, row, self.columns)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if self.tb is not None:
            self.tb.close()


def write_atomic(path: Path, text: str | bytes) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    mode = "wb" if isinstance(text, bytes) else "w"
    with open(tmp, mode) as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
