"""Small helpers the benchmark scripts share: percentiles and writing figures."""
from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent.parent / "out" / "bench"


def stats(samples) -> dict:
    """Median, p99, mean, max and count of a sample list."""
    a = np.asarray(samples, dtype=float)
    return {"n": int(a.size), "median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "mean": float(a.mean()), "max": float(a.max())}


def write(name: str, figures: dict) -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.json"
    figures = {"benchmark": name, "when": time.strftime("%Y-%m-%dT%H:%M:%S"), "machine": platform.machine(),
               "python": platform.python_version(), **figures}
    path.write_text(json.dumps(figures, indent=2))
    return path


def table(rows: list[tuple], header: tuple) -> str:
    cols = list(zip(header, *rows))
    widths = [max(len(str(c)) for c in col) for col in cols]
    line = lambda r: "  ".join(str(c).rjust(w) for c, w in zip(r, widths))
    return "\n".join([line(header), line(tuple("-" * w for w in widths))] + [line(r) for r in rows])
