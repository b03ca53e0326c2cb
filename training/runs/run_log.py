"""A training run's loss log: one CSV row per logged step, and a PNG plot of every column."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


class LossLog:
    """``losses.csv`` in a run folder: a ``step`` column, then one column per loss term.

    On resume, rows past the checkpoint's step (written after the last checkpoint of an interrupted
    run) are dropped so the log matches the weights.
    """

    def __init__(self, path: Path, resume_step: int) -> None:
        self.path = path
        self.rows: list[dict[str, float]] = []
        if path.exists():
            with path.open(newline="") as file:
                self.rows = [
                    {key: float(value) for key, value in row.items()}
                    for row in csv.DictReader(file)
                    if float(row["step"]) <= resume_step
                ]
        self._rewrite()

    def append(self, step: int, values: dict[str, float]) -> None:
        row = {"step": float(step), **values}
        if self.rows and list(row) != list(self.rows[0]):
            raise ValueError(f"{self.path}: columns changed from {list(self.rows[0])} to {list(row)}")
        new_file = not self.rows
        self.rows.append(row)
        with self.path.open("a", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(row))
            if new_file:
                writer.writeheader()
            writer.writerow(row)

    def plot(self, path: Path, title: str) -> None:
        """Write a PNG with one log-scale curve per loss column against the step."""
        if not self.rows:
            return
        steps = [row["step"] for row in self.rows]
        figure, axes = plt.subplots(figsize=(8, 4.5))
        for column in self.rows[0]:
            if column != "step":
                axes.plot(steps, [max(row[column], 1e-12) for row in self.rows], label=column)
        axes.set_yscale("log")
        axes.set_xlabel("step")
        axes.set_title(title)
        axes.grid(alpha=0.3)
        axes.legend(fontsize="small")
        figure.tight_layout()
        figure.savefig(path, dpi=100)
        plt.close(figure)

    def _rewrite(self) -> None:
        if not self.rows:
            self.path.unlink(missing_ok=True)
            return
        with self.path.open("w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(self.rows[0]))
            writer.writeheader()
            writer.writerows(self.rows)
