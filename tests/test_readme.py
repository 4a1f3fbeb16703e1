"""The README's Python examples run as written, in order, in a scratch folder.

The blocks share one namespace (a reader runs them one after the other), and the scratch folder
holds a copy of ``examples/`` so that the paths the README uses resolve.
"""

from __future__ import annotations

import re
import shutil
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(encoding="utf-8"), flags=re.S)


def test_readme_examples_run(tmp_path, monkeypatch):
    assert len(BLOCKS) >= 3
    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict = {"__name__": "__readme__"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the paper's leg warns by design
        for index, code in enumerate(BLOCKS):
            exec(compile(code, f"README.md python block {index + 1}", "exec"), namespace)
