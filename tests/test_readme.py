"""The README's and the guide's examples run, and the results they show are what the code gives.

README.md: the Python blocks run as written, in order, in one namespace (a reader runs them one
after the other), in a scratch folder that holds a copy of ``examples/``. What they show is
compared with what they produce:

* a Python block followed by a ```` ```text ```` block: the block's printed output must be that
  text (line by line, trailing spaces ignored);
* ``print(...)`` followed by full-line comments: the printed line must read as the comments
  (joined by spaces; ``(...)`` and a trailing ``...`` stand for any text);
* a comment after an expression, an assignment or a ``print`` of several values: each of its
  comma-separated fields (one per value of a tuple or per argument of ``print``) that states a
  result is checked: a quoted string must equal the value, ``(a, b)`` its shape, a leading
  number (or the last ``= number`` of the field) the value to the digits shown, ``True`` /
  ``False`` / ``bool`` its truth value or type. Other fields (units, prose) are descriptions;
* a ```` ```console ```` block of ``tractionlab check FILE``: the command's output (``...``
  stands for any lines).

docs/: the ``>>>`` examples of the guide's pages and of the package's docstrings run as doctests,
their expected output compared (``make docs`` runs the same pages with Sphinx's doctest builder).
"""

from __future__ import annotations

import ast
import contextlib
import doctest
import importlib
import io
import pkgutil
import re
import shutil
import tokenize
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: The documentation's pages with examples (``>>>``), checked as doctests.
GUIDE_PAGES = [
    page
    for page in sorted((ROOT / "docs").glob("*.rst")) + sorted((ROOT / "docs" / "guide").glob("*.rst"))
    if ">>> " in page.read_text(encoding="utf-8")
]
#: The flags of Sphinx's doctest builder (``doctest_default_flags`` in docs/conf.py), so both runs
#: agree; the message of a documented error is compared too.
DOCTEST_FLAGS = doctest.ELLIPSIS | doctest.DONT_ACCEPT_TRUE_FOR_1
#: The console commands whose shown output is compared (the others take too long or need files
#: that the README only describes).
CONSOLE_COMMANDS = ("check",)


@dataclass(frozen=True)
class Block:
    """A fenced block of the README: its language, code, first line and the output shown after it."""

    lang: str
    code: str
    line: int
    output: str | None = None


def readme_blocks(text: str) -> list[Block]:
    """The README's fenced blocks in order; a python block takes the ```text block right after it."""
    fence = re.compile(r"^```(\w*)\n(.*?)^```\n?", flags=re.S | re.M)
    found = [
        (m.group(1), m.group(2), text.count("\n", 0, m.start()) + 2, m.start(), m.end()) for m in fence.finditer(text)
    ]
    blocks: list[Block] = []
    for i, (lang, code, line, _, end) in enumerate(found):
        output = None
        if lang == "python" and i + 1 < len(found):
            next_lang, next_code, _, next_start, _ = found[i + 1]
            if next_lang == "text" and not text[end:next_start].strip():
                output = next_code
        blocks.append(Block(lang, code, line, output))
    return blocks


@dataclass
class Checks:
    """What a run compared, and what did not match (with README line numbers)."""

    made: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)

    def expect(self, ok: bool, where: str, message: str) -> None:
        self.made.append(where)
        if not ok:
            self.failures.append(f"{where}: {message}")


def _comments(code: str) -> dict[int, tuple[str, bool]]:
    """``{line: (comment text, whether the line holds only the comment)}`` of a block (1-based)."""
    lines = code.splitlines()
    found: dict[int, tuple[str, bool]] = {}
    for tok in tokenize.generate_tokens(io.StringIO(code).readline):
        if tok.type == tokenize.COMMENT:
            row, col = tok.start
            found[row] = (tok.string.lstrip("#").strip(), not lines[row - 1][:col].strip())
    return found


def _fields(comment: str) -> list[str]:
    """Split a comment at its top-level commas (not inside brackets or quotes)."""
    out, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(comment):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(comment[start:i].strip())
            start = i + 1
    out.append(comment[start:].strip())
    return out


_NUMBER = r"[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?"


def _scalar(value: Any) -> float | None:
    try:
        arr = np.asarray(value)
    except Exception:  # any object that is not array-like is not a number
        return None
    if arr.size != 1 or arr.dtype.kind not in "iuf":
        return None
    return float(arr.reshape(()))


def check_field(text: str, value: Any) -> tuple[bool, str] | None:
    """Compare one comment field with a value; None if the field states no checkable result."""
    if m := re.fullmatch(r"""(["'])(.*?)\1(\s.*)?""", text, flags=re.S):
        actual = str(np.asarray(value).reshape(())) if np.ndim(value) == 0 and not isinstance(value, str) else value
        return actual == m.group(2), f"is {actual!r}, the comment says {m.group(2)!r}"
    if m := re.match(r"\((\d+(?:,\s*\d+)*),?\)", text):
        expected = tuple(int(x) for x in m.group(1).split(","))
        actual = tuple(value) if isinstance(value, tuple) else getattr(value, "shape", None)
        return actual == expected, f"has shape {actual}, the comment says {expected}"
    if m := re.match(r"(True|False|bool)\b", text):
        if m.group(1) == "bool":
            return isinstance(value, bool | np.bool_), f"is a {type(value).__name__}, the comment says bool"
        return bool(value) == (m.group(1) == "True"), f"is {value!r}, the comment says {m.group(1)}"
    number = re.match(rf"({_NUMBER})(?![\w.])", text) or re.search(rf"=\s*({_NUMBER})(?![\w.])[^=]*$", text)
    actual = _scalar(value)
    if number is None or actual is None:
        return None
    shown = number.group(1)
    mantissa = shown.lower().split("e")[0]
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    exponent = int(shown.lower().split("e")[1]) if "e" in shown.lower() else 0
    tolerance = 0.5 * 10.0 ** (exponent - decimals)
    return abs(actual - float(shown)) <= tolerance * (1 + 1e-9), f"is {actual:.6g}, the comment says {shown}"


def check_comment(comment: str, values: list[Any], whole: Any, where: str, checks: Checks) -> None:
    """Check each field of ``comment`` against its value (one field per value), or the first
    field against the whole value when the counts differ."""
    fields = _fields(comment)
    pairs = list(zip(fields, values, strict=True)) if len(fields) == len(values) else [(fields[0], whole)]
    for i, (text, value) in enumerate(pairs):
        result = check_field(text, value)
        if result is not None:
            ok, message = result
            checks.expect(ok, where, f"value {i + 1} {message}" if len(values) > 1 else message)


def printed_as(printed: str, comment: str) -> bool:
    """Whether ``printed`` reads as ``comment``: whitespace-insensitive, ``(...)``/``...`` any text."""
    words = re.sub(r"\s+", " ", comment).strip()
    parts = re.split(r"\(\.\.\.\)|\.\.\.", words)
    pattern = ".*".join(re.escape(p.strip()) for p in parts)
    return re.fullmatch(r"\s*" + pattern.replace(r"\ ", r"\s+") + r"\s*", printed, flags=re.S) is not None


def _print_call(node: ast.stmt) -> ast.Call | None:
    """The call of a ``print(...)`` statement, or None for any other statement."""
    if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
        func = node.value.func
        if isinstance(func, ast.Name) and func.id == "print":
            return node.value
    return None


def _following_comments(comments: dict[int, tuple[str, bool]], line: int) -> list[str]:
    out = []
    while (line + 1) in comments and comments[line + 1][1]:
        line += 1
        out.append(comments[line][0])
    return out


@dataclass(frozen=True)
class Ran:
    """What one statement gave: the values its inline comment may describe, and its output."""

    values: list[Any] | None
    whole: Any
    printed: str


def run_statement(node: ast.stmt, namespace: dict, filename: str) -> Ran:
    """Run one statement as written (an expression is evaluated once, to keep its value)."""
    out = io.StringIO()
    values: list[Any] | None = None
    whole: Any = None
    call = _print_call(node)
    with contextlib.redirect_stdout(out):
        if call is not None and not call.keywords:
            values = [eval(compile(ast.Expression(a), filename, "eval"), namespace) for a in call.args]
            print(*values)
            whole = tuple(values)
        elif isinstance(node, ast.Expr):
            whole = eval(compile(ast.Expression(node.value), filename, "eval"), namespace)
        else:
            exec(compile(ast.Module([node], type_ignores=[]), filename, "exec"), namespace)
            if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
                whole = namespace[node.targets[0].id]
            else:
                return Ran(None, None, out.getvalue())
    if values is None:
        values = list(whole) if isinstance(whole, tuple) else [whole]
    return Ran(values, whole, out.getvalue())


def run_block(block: Block, namespace: dict, checks: Checks) -> str:
    """Run a python block statement by statement, checking its comments; return its output."""
    tree = ast.parse(block.code)
    comments = _comments(block.code)
    printed = []
    for node in tree.body:
        end = node.end_lineno or node.lineno
        where = f"README.md line {block.line + end - 1}"
        ran = run_statement(node, namespace, f"README.md python block at line {block.line}")
        out = ran.printed
        printed.append(out)
        inline = comments.get(end)
        if inline and not inline[1] and ran.values is not None:
            check_comment(inline[0], ran.values, ran.whole, where, checks)
        below = _following_comments(comments, end)
        if _print_call(node) is not None and below:
            expected = " ".join(below)
            checks.expect(printed_as(out, expected), where, f"printed {out.strip()!r}, the comments say {expected!r}")
    return "".join(printed)


def same_lines(actual: str, expected: str) -> bool:
    def norm(s: str) -> list[str]:
        return [line.rstrip() for line in s.strip("\n").splitlines()]

    return norm(actual) == norm(expected)


def console_checks(block: Block, checks: Checks) -> None:
    """Run the ``tractionlab check FILE`` commands of a console block and compare their output."""
    from tractionlab.app.cli import main

    chunks = re.split(r"^\$ ", block.code, flags=re.M)[1:]
    for chunk in chunks:
        command, _, shown = chunk.partition("\n")
        argv = command.split("#")[0].split()
        if argv[:1] != ["tractionlab"] or argv[1:2] != ["check"] or not Path(argv[2]).is_file():
            continue
        out = io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            main(argv[1:])
        shown_lines = shown.strip("\n").splitlines()
        pattern = "\n".join(".*" if line.strip() == "..." else re.escape(line.rstrip()) for line in shown_lines)
        actual = "\n".join(line.rstrip() for line in out.getvalue().strip("\n").splitlines())
        checks.expect(
            re.fullmatch(pattern, actual, flags=re.S) is not None,
            f"README.md line {block.line}",
            f"`{command.strip()}` printed:\n{out.getvalue()}",
        )


def run_readme(text: str, scratch: Path) -> Checks:
    """Run every python and console block of a README text in ``scratch``; return the checks."""
    shutil.copytree(ROOT / "examples", scratch / "examples", dirs_exist_ok=True)
    checks = Checks()
    namespace: dict = {"__name__": "__readme__"}
    with contextlib.chdir(scratch), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the paper's leg warns by design
        for block in readme_blocks(text):
            if block.lang == "python":
                output = run_block(block, namespace, checks)
                if block.output is not None:
                    checks.expect(
                        same_lines(output, block.output),
                        f"README.md line {block.line}",
                        f"the block printed\n{output}\nthe README shows\n{block.output}",
                    )
            elif block.lang == "console" and any(f"tractionlab {c} " in block.code for c in CONSOLE_COMMANDS):
                console_checks(block, checks)
    return checks


@pytest.fixture(autouse=True)
def _agg(monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")


def test_readme_examples_run_and_show_their_results(tmp_path):
    checks = run_readme(README.read_text(encoding="utf-8"), tmp_path)
    assert checks.made, "the README shows no result that the test could compare"
    assert not checks.failures, "README results differ from the code's:\n" + "\n".join(checks.failures)


#: The guide's Markdown pages written like the README (Python blocks, their output in text blocks).
MARKDOWN_PAGES = [ROOT / "docs" / "guide" / name for name in ("safety-promises.md", "performance-figures.md")]


@pytest.mark.parametrize("page", MARKDOWN_PAGES, ids=lambda p: p.name)
def test_markdown_guide_pages_show_their_results(page, tmp_path):
    checks = run_readme(page.read_text(encoding="utf-8"), tmp_path)
    assert checks.made, f"{page.name} shows no result that the test could compare"
    assert not checks.failures, f"{page.name} results differ from the code's:\n" + "\n".join(checks.failures)


# -- the checker can fail: each kind of shown result, right and wrong ---------------------------


def _agrees(text: str, value: Any) -> bool | None:
    """Whether a comment field agrees with a value (None: the field states nothing checkable)."""
    result = check_field(text, value)
    return None if result is None else result[0]


def test_comment_fields_are_compared():
    binding = np.asarray("", dtype="<U1")
    assert check_field('""', binding) == (True, "is '', the comment says ''")
    assert _agrees('"cable 2 max"', binding) is False
    assert _agrees("0.387 m", 0.3866287580198664) is True
    assert _agrees("0.386 m", 0.3866287580198664) is False
    assert _agrees("M(x) = I = m L^2 / 3 = 3.78 kg m^2", 3.78) is True
    assert _agrees("M(x) = I = m L^2 / 3 = 3.87 kg m^2", 3.78) is False
    assert _agrees("(61, 2) m", np.zeros((61, 2))) is True
    assert _agrees("(61, 3) m", np.zeros((61, 2))) is False
    assert _agrees("bool", np.True_) is True
    assert _agrees("bool", 1.0) is False
    assert _agrees("9.5e-7", 9.54e-7) is True
    assert _agrees("9.5e-7", 9.6e-7) is False
    assert check_field("N", 197.8) is None  # a unit is a description
    assert check_field("14 kg", object()) is None  # a number beside a value that is not one


def test_printed_comments_and_text_blocks_are_compared(tmp_path):
    text = (
        "```python\nx = 2.0\nprint(f'x is {x:.1f} (about two)')\n# x is 2.0 (...)\n"
        "print('a', 'b')\n# a c\ny = x * 3  # 6.0\nz = (x, x > 1)\nz  # 2.0, False\n```\n\n"
        "```python\nprint('one')\nprint('two')\n```\n\n```text\none\nthree\n```\n"
    )
    checks = run_readme(text, tmp_path)
    assert len(checks.made) == 6
    failed = [f.split(":")[0] for f in checks.failures]
    assert failed == ["README.md line 5", "README.md line 9", "README.md line 13"], checks.failures


def test_a_wrong_comment_on_binding_is_caught(tmp_path):
    """A page's tension example that states a binding limit: the check sees the comment's value.

    (The README used to show this example with a wrong comment, "cable 2 max" for a feasible
    demand; the example now lives in docs/guide/traction.rst, whose doctest compares it.)
    """
    example = (
        "```python\n"
        "import tractionlab as tl\n"
        "robot = tl.Robot.paper()\n"
        "d = robot.tensions(5.0, 200.0, 0.1)\n"
        "d.tensions, d.feasible, d.binding, d.margin, d.traction_range        # N, True, {binding}, N, N\n"
        "```\n"
    )
    for binding, wrong in (('""', False), ('"cable 2 max"', True)):
        checks = Checks()
        with contextlib.chdir(tmp_path), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            (block,) = readme_blocks(example.format(binding=binding))
            run_block(block, {}, checks)
        assert checks.made
        assert any("cable 2 max" in f for f in checks.failures) == wrong, checks.failures


# -- the guide's and the docstrings' doctests -----------------------------------------------------


def _run_doctest(test: doctest.DocTest) -> str:
    report = io.StringIO()
    runner = doctest.DocTestRunner(optionflags=DOCTEST_FLAGS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runner.run(test, out=report.write)
    return report.getvalue() if runner.failures else ""


@pytest.mark.parametrize("page", GUIDE_PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_guide_examples_show_what_the_code_prints(page, monkeypatch):
    monkeypatch.chdir(ROOT)  # the pages name files as seen from the repository's root
    text = page.read_text(encoding="utf-8")
    test = doctest.DocTestParser().get_doctest(text, {"__name__": "__guide__"}, page.name, str(page), 0)
    report = _run_doctest(test)
    assert not report, f"{page.name}:\n{report}"


def test_a_wrong_documented_output_fails(monkeypatch):
    """The guide's check can fail: the model page with one printed number changed."""
    monkeypatch.chdir(ROOT)
    page = ROOT / "docs" / "guide" / "model.rst"
    text = page.read_text(encoding="utf-8")
    assert "m = 14.0 kg, L_L = 0.9 m, I = 3.78 kg m^2" in text
    wrong = text.replace("m = 14.0 kg, L_L = 0.9 m, I = 3.78 kg m^2", "m = 14.0 kg, L_L = 0.9 m, I = 3.87 kg m^2")
    report = _run_doctest(doctest.DocTestParser().get_doctest(wrong, {}, page.name, str(page), 0))
    assert "I = 3.87 kg m^2" in report and "I = 3.78 kg m^2" in report


def _modules() -> list[str]:
    import tractionlab

    names = (m.name for m in pkgutil.walk_packages(tractionlab.__path__, "tractionlab."))
    # Alembic's migration scripts run only inside Alembic (they read its context when imported)
    return ["tractionlab", *(n for n in names if ".migrations" not in n)]


def test_docstring_examples_show_what_the_code_prints():
    finder = doctest.DocTestFinder()
    failures, examples = [], 0
    for name in _modules():
        module = importlib.import_module(name)
        for test in finder.find(module, name):
            examples += len(test.examples)
            if report := _run_doctest(test):
                failures.append(report)
    assert examples >= 1
    assert not failures, "\n".join(failures)
