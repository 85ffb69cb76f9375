"""A per-image results table (WTA and pipeline errors, other metrics) with overall rows, as text/CSV/JSON."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["ResultsTable"]


def _fmt(value: Any, percent: bool) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return f"{100 * value:.2f}" if percent else f"{value:.3f}"
    return str(value)


class ResultsTable:
    """Rows of per-image numbers and the overall mean of every numeric column.

    Rates (``wta_error``, ``pipeline_error``, ``bad*``, ``d1*``, ``wta_lr_consistent``) are fractions; :meth:`format` shows them as
    percent, other columns (``epe*``, seconds) as they are. The overall row is the mean over images of
    every column, NaN entries (images without valid pixels) left out, with ``n`` the images counted.
    Writers never overwrite: an existing path raises FileExistsError naming it.

    Args:
        columns: the column order (after ``name``); columns first seen in :meth:`add` are appended.
        title: printed above the text table.
    """

    PERCENT_PREFIXES = ("wta_error", "pipeline_error", "bad", "d1", "wta_lr_consistent")

    def __init__(self, columns: Iterable[str] = ("wta_error", "pipeline_error"), title: str = "") -> None:
        self.columns: list[str] = list(columns)
        self.title = title
        self.rows: list[dict[str, Any]] = []

    def add(self, name: str, **values: float) -> None:
        """One image's row, e.g. ``add("kitti2015/000000_10", wta_error=0.21, pipeline_error=0.05, epe=1.3)``."""
        row: dict[str, Any] = {"name": str(name)}
        for key, value in values.items():
            if key == "name":
                raise ValueError("'name' is the row label, not a column")
            if key not in self.columns:
                self.columns.append(key)
            row[key] = float(value.item() if hasattr(value, "item") else value)
        self.rows.append(row)

    def overall(self) -> dict[str, Any]:
        """The mean row over images (NaN skipped), ``name = "overall"``."""
        out: dict[str, Any] = {"name": "overall"}
        for col in self.columns:
            vals = [r[col] for r in self.rows if col in r and not math.isnan(r[col])]
            out[col] = sum(vals) / len(vals) if vals else float("nan")
        out["n"] = float(len(self.rows))
        return out

    def _is_percent(self, col: str) -> bool:
        return col.startswith(self.PERCENT_PREFIXES)

    def format(self) -> str:
        """A fixed-width text table (rates in %), per-image rows then the overall row."""
        heads = ["name"] + [f"{c} (%)" if self._is_percent(c) else c for c in self.columns]
        body = [
            [r["name"]] + [_fmt(r.get(c, float("nan")), self._is_percent(c)) for c in self.columns] for r in self.rows
        ]
        total = self.overall()
        foot = [f"overall ({len(self.rows)})"] + [_fmt(total[c], self._is_percent(c)) for c in self.columns]
        widths = [max(len(x) for x in col) for col in zip(heads, *body, foot)]
        line = lambda cells: "  ".join(  # noqa: E731
            c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))
        )
        rule = "-" * (sum(widths) + 2 * (len(widths) - 1))
        parts = (
            ([self.title] if self.title else []) + [line(heads), rule] + [line(b) for b in body] + [rule, line(foot)]
        )
        return "\n".join(parts)

    def __str__(self) -> str:
        return self.format()

    @staticmethod
    def _new_file(path: str | Path) -> Path:
        path = Path(path)
        if path.exists():
            raise FileExistsError(f"{path} exists; results are never overwritten, choose another path")
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def write_csv(self, path: str | Path) -> Path:
        """Per-image rows then the overall row (fractions, not percent). FileExistsError if ``path`` exists."""
        path = self._new_file(path)
        with open(path, "x", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=["name", *self.columns, "n"], restval="")
            writer.writeheader()
            writer.writerows(self.rows)
            writer.writerow(self.overall())
        return path

    def write_json(self, path: str | Path) -> Path:
        """``{"title", "columns", "rows", "overall"}`` (NaN as null). FileExistsError if ``path`` exists."""
        path = self._new_file(path)
        clean = lambda row: {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}  # noqa: E731
        doc = {
            "title": self.title,
            "columns": self.columns,
            "rows": [clean(r) for r in self.rows],
            "overall": clean(self.overall()),
        }
        with open(path, "x") as f:
            json.dump(doc, f, indent=2)
        return path
