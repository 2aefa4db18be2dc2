"""The paper's own results, shipped as data (``paper_results.toml``).

Per-participant figure data (value and 95 % CI of each participant's median
and 10th/90th percentile per setting, SI units) and the tables of pairwise
comparisons (median difference, 95 % CI, p, hypothesis and the paper's
verdict, in the tables' units), each with the figure or table it comes from.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

PATH = Path(__file__).with_name("paper_results.toml")


@dataclass(frozen=True)
class PaperResults:
    raw: dict[str, Any]

    def series(self, measure: str, statistic: str, setting: str) -> dict[str, Any]:
        return self.raw["participants"][measure][statistic][setting]

    def participants(self, measure: str, statistic: str, setting: str) -> list[float]:
        """The 24 participants' values (SI units)."""
        return [v[0] for v in self.series(measure, statistic, setting)["values"]]

    def cis(self, measure: str, statistic: str, setting: str) -> list[tuple[float, float]]:
        return [(v[1], v[2]) for v in self.series(measure, statistic, setting)["values"]]

    def summary(self, measure: str, statistic: str, setting: str) -> float:
        """Median over participants of the per-participant statistic (SI units)."""
        return float(np.median(self.participants(measure, statistic, setting)))

    def pair(self, measure: str, statistic: str, first: str, second: str) -> dict[str, Any] | None:
        return self.raw["pairs"].get(measure, {}).get(statistic, {}).get(f"{first} - {second}")

    def source(self, measure: str, statistic: str, setting: str) -> str:
        return self.series(measure, statistic, setting)["source"]


def load(path: Path = PATH) -> PaperResults:
    with path.open("rb") as f:
        return PaperResults(tomllib.load(f))


PAPER = load()
