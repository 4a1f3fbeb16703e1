"""List the numpydoc problems of the public API's docstrings (for their owners; not part of the build).

Usage: ``python docs/check_docstrings.py [--all]``. Every public name (``tractionlab.__all__``
and each module's ``__all__``) and the public methods and properties of its classes are
validated with ``numpydoc.validate``; one line per problem: ``file:line  object  code  message``.
The optional sections (See Also, Examples, Extended Summary: SA01, EX01, ES01) are left out
unless ``--all`` is given. Exit status 1 when a problem is listed.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import sys
import warnings
from collections import Counter

from numpydoc.validate import validate  # type: ignore[import-untyped]

OPTIONAL = {"SA01", "EX01", "ES01"}


def public_objects() -> dict[str, object]:
    """``{qualified name where defined: object}`` for every public class, function and method."""
    import tractionlab

    modules = [tractionlab] + [
        importlib.import_module(m.name)
        for m in pkgutil.walk_packages(tractionlab.__path__, "tractionlab.")
        if ".migrations" not in m.name  # Alembic's scripts: they run only under Alembic
    ]
    found: dict[str, object] = {}
    for module in modules:
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if not (inspect.isclass(obj) or inspect.isroutine(obj)):
                continue
            qualified = f"{obj.__module__}.{obj.__qualname__}"
            found[qualified] = obj
            if inspect.isclass(obj):
                for member, value in vars(obj).items():
                    if member.startswith("_"):
                        continue
                    if inspect.isfunction(value) or isinstance(value, classmethod | staticmethod | property):
                        found[f"{qualified}.{member}"] = value
    return found


def main(argv: list[str]) -> int:
    warnings.simplefilter("ignore")
    skip = set() if "--all" in argv else OPTIONAL
    counts: Counter[str] = Counter()
    for qualified in sorted(public_objects()):
        result = validate(qualified)
        where = f"{result.get('file') or '?'}:{result.get('file_line') or '?'}"
        for code, message in result["errors"]:
            if code in skip:
                continue
            counts[code] += 1
            print(f"{where}  {qualified}  {code}  {message}")
    print("problems by code:", dict(counts.most_common()) or "none", file=sys.stderr)
    return 1 if counts else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
