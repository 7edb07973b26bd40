"""Which code computed a sweep's rows: a short hash of the package's computing code and data.

A sweep folder records :func:`code_fingerprint`; a rerun with another fingerprint refuses to mix its rows with
the stored ones. The hash covers what can change a number and nothing else:

* every file of the package but :data:`PRESENTATION_MODULES` (the report's and benchmarks' code), by its path
  and contents; Python's caches are left out;
* a Python module by its syntax tree, not its text (:func:`code_text`): comments, docstrings, other bare string
  statements, blank lines, line breaks and the layout of expressions do not count, so editing documentation does
  not strand a half-finished sweep. Every name, operator, literal and statement does count.

The tree is written out by :func:`_dump`, which leaves out empty and missing fields, so the hash does not change
when a newer Python adds an optional field to a node (as 3.12 added ``type_params`` to functions).
"""

from __future__ import annotations

import ast
import functools
import hashlib
from pathlib import Path

#: Modules that do not change a sweep's numbers, left out of :func:`code_fingerprint`.
PRESENTATION_MODULES = ("bench.py", "report")


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """The fingerprint (16 hex digits) of the installed torchcap package (:func:`package_fingerprint`)."""
    return package_fingerprint(Path(__file__).resolve().parent)


def package_fingerprint(root: Path) -> str:
    """The fingerprint of the package files under ``root``: their relative paths and :func:`code_text`."""
    digest = hashlib.sha1()
    files = sorted(p for p in Path(root).rglob("*") if p.is_file() and "__pycache__" not in p.parts
                   and p.relative_to(root).parts[0] not in PRESENTATION_MODULES)
    for path in files:
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + code_text(path) + b"\0")
    return digest.hexdigest()[:16]


def code_text(path: Path) -> bytes:
    """What of one file counts: a Python module's syntax tree without its bare strings, any other file's bytes.

    A module that does not parse counts by its bytes (it cannot run, but its edits still change the hash)."""
    data = Path(path).read_bytes()
    if Path(path).suffix != ".py":
        return data
    try:
        tree = ast.parse(data)
    except (SyntaxError, ValueError):
        return data
    return _dump(_strip_bare_strings(tree)).encode()


def _strip_bare_strings(tree: ast.AST) -> ast.AST:
    """Drop every statement that is only a string (docstrings, attribute docs): they compute nothing."""
    for node in ast.walk(tree):
        for name, value in ast.iter_fields(node):
            if isinstance(value, list) and value and isinstance(value[0], ast.stmt):
                setattr(node, name, [s for s in value if not _is_bare_string(s)])
    return tree


def _is_bare_string(stmt: ast.stmt) -> bool:
    return isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str)


def _dump(node) -> str:
    """A node as text: its type and its non-empty fields, recursively (no line numbers)."""
    if isinstance(node, ast.AST):
        parts = [f"{name}={_dump(value)}" for name, value in ast.iter_fields(node)
                 if value is not None and value != []]
        return f"{type(node).__name__}({','.join(parts)})"
    if isinstance(node, list):
        return f"[{','.join(_dump(item) for item in node)}]"
    return repr(node)
