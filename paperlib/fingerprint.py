"""What shapes a result: a run's settings and the source of the code that trains it, as digests, and how two differ."""

from __future__ import annotations

import ast
import hashlib
import json
from functools import cache
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
# Fingerprinted by value, not by source: a profile's numbers are in each run's settings, and a method's
# definition (its skill choice, head and start functions, with their source) in its runs' settings.
BY_VALUE = frozenset({"config", "methods"})


def digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def local_imports(module: str) -> set[str]:
    """The paperlib modules `module` imports (at any depth of its code, lazy imports included)."""
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            names = [node.module.split(".")[0]] if node.module else [a.name for a in node.names]
            found |= {n for n in names if (PACKAGE / f"{n}.py").exists()}
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("paperlib."):
            found.add(node.module.split(".")[1])
    return found - {module}


def closure(modules) -> list[str]:
    """`modules` and every paperlib module they import, directly or not."""
    seen, todo = set(), list(modules)
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += sorted(local_imports(m))
    return sorted(seen)


@cache
def _normalised_source(module: str, mtime_ns: int) -> str:
    """The module's syntax tree without docstrings: comments, blank lines and docstrings are no change."""
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def code(entry_modules) -> dict:
    """The digest of the code that `entry_modules` run: their import closure, less what is fingerprinted by value."""
    mods = [m for m in closure(entry_modules) if m not in BY_VALUE]
    per = {m: digest(_normalised_source(m, (PACKAGE / f"{m}.py").stat().st_mtime_ns)) for m in mods}
    return dict(digest=digest(per), modules=per)


REPOSITORY = PACKAGE.parent


def inputs(notebook: str) -> dict:
    """Digests of what a run reads besides the package, by content (never by date: a fresh clone or a
    rebuilt environment changes no result): its notebook's code and the environment lock. The code is that of
    every code cell but the one tagged `parameters`: make passes each parameter that shapes a result, so a
    default edited (and saved) in JupyterLab is no change."""
    nb = REPOSITORY / "notebooks" / f"{notebook}.ipynb"
    lock = REPOSITORY / "environment.lock"
    cells = (
        [
            "".join(c["source"])  # a cell's source is one string or a list of lines: the same code either way
            for c in json.loads(nb.read_text())["cells"]
            if c["cell_type"] == "code" and "parameters" not in c.get("metadata", {}).get("tags", [])
        ]
        if nb.exists()
        else None
    )
    return {
        f"notebooks/{notebook}.ipynb": digest(cells),
        "environment.lock": digest(lock.read_text() if lock.exists() else None),
    }


def with_inputs(fp: dict, notebook: str) -> dict:
    """A run fingerprint (settings + code) with `inputs(notebook)` counted as code."""
    modules = {**fp["code"]["modules"], **inputs(notebook)}
    code = dict(digest=digest(modules), modules=modules)
    return dict(digest=digest([fp["settings"], code["digest"]]), settings=fp["settings"], code=code)


def flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def differences(then: dict, now: dict) -> list[str]:
    """'key: then -> now' for every setting that differs (nested dicts flattened with dots)."""
    a, b = flatten(then), flatten(now)
    missing = object()
    return [
        f"{k}: {a.get(k, '(absent)')!r} then, {b.get(k, '(absent)')!r} now"
        for k in sorted(set(a) | set(b))
        if a.get(k, missing) != b.get(k, missing)
    ]
