"""``RUN_DIR/progress.csv`` (SB3's CSV logger, standard columns) and optional TensorBoard logs."""

from __future__ import annotations

import csv
from pathlib import Path

from stable_baselines3.common.logger import CSVOutputFormat, Logger, make_output_format

from seerl.rundir import PROGRESS

STEP_COLUMN = "time/total_timesteps"


class ResumedCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer that keeps the rows of an earlier attempt up to ``keep_until`` env steps.

    Rows after the last snapshot belong to the cycle that a resume trains again, so they go.
    """

    def __init__(self, filename: str, keep_until: int) -> None:
        path = Path(filename)
        lines = path.read_text().splitlines(keepends=True) if path.is_file() else []
        super().__init__(filename)  # truncates the file
        if not lines:
            return
        header = next(csv.reader([lines[0]]))
        col = header.index(STEP_COLUMN) if STEP_COLUMN in header else None
        kept = []
        for line in lines[1:]:
            row = next(csv.reader([line]), [])
            try:
                step = float(row[col]) if col is not None and row[col] else None
            except (IndexError, ValueError):
                step = None
            if step is not None and step <= keep_until:
                kept.append(line if line.endswith("\n") else line + "\n")
        self.keys = header
        self.file.write(lines[0] if lines[0].endswith("\n") else lines[0] + "\n")
        self.file.writelines(kept)
        self.file.flush()


def make_logger(run_dir: Path, *, resume_from: int | None, tensorboard: bool) -> Logger:
    """Logger writing progress.csv (continued after ``resume_from`` env steps) and maybe TB."""
    run_dir = Path(run_dir)
    filename = str(run_dir / PROGRESS)
    if resume_from is None:
        formats = [CSVOutputFormat(filename)]
    else:
        formats = [ResumedCSVOutputFormat(filename, resume_from)]
    if tensorboard:
        formats.append(make_output_format("tensorboard", str(run_dir / "tb")))
    return Logger(folder=str(run_dir), output_formats=formats)
