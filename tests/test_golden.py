"""The default reproduction (seed 2024) against the numbers it gave before the redesign of issue 10.

``tests/data/reproduce_seed2024.json`` is the ``results.json`` that ``tractionlab reproduce``
wrote at commit 231305e (the flat package, before the layers and the loop engine). Every number
must agree to 1e-12 (relative), every string but the run's own (version, backend, wall time)
exactly: a change that moves a number of the paper's studies fails here, and whoever makes it
on purpose regenerates the file and says why in the commit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from tractionlab.paper.scenario import Scenario
from tractionlab.paper.studies import reproduce

GOLDEN = Path(__file__).parent / "data" / "reproduce_seed2024.json"
#: Fields that describe the run, not its results.
RUN_FIELDS = {"wall_time_s", "version", "backend"}


def _differences(a: Any, b: Any, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))} in one only"]
        return [d for k in a if k not in RUN_FIELDS for d in _differences(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _differences(x, y, f"{path}[{i}]")]
    if isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        same = a == b or math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)
        return [] if same else [f"{path}: {a!r} != {b!r}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def test_differences_can_fail() -> None:
    assert _differences({"a": [1.0, "x"]}, {"a": [1.0 + 1e-9, "x"]}) == ["/a[0]: 1.0 != 1.000000001"]
    assert _differences({"a": 1.0, "wall_time_s": 1.0}, {"a": 1.0 + 1e-15, "wall_time_s": 2.0}) == []


def test_default_reproduction_is_unchanged(tmp_path: Path) -> None:
    reproduce(Scenario.paper(), tmp_path)
    new = json.loads((tmp_path / "results.json").read_text())
    old = json.loads(GOLDEN.read_text())
    assert _differences(old, new) == []
