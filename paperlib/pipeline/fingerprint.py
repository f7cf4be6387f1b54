"""What shapes a result: a run's settings and the source of the code that trains it, as digests, and how two differ."""

from __future__ import annotations

import ast
import hashlib
import json
import os
from functools import cache
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent
# Fingerprinted by value, not by source: the hyperparameters and a profile's numbers are in each run's
# settings, and a method's definition (its skill choice, head and start functions, with their source) in its
# runs' settings.
BY_VALUE = frozenset({"rl.hyperparameters", "experiment.profiles", "experiment.methods"})


def digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def source_file(module: str) -> Path | None:
    """The file of paperlib's module `module` ('rl.agents'; a package's is its __init__), or None."""
    base = PACKAGE.joinpath(*module.split("."))
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def local_imports(module: str) -> set[str]:
    """The paperlib modules `module` imports, as dotted names below paperlib ('rl.agents'), at any depth of
    its code (lazy imports included). A package's __init__ that an import runs on the way holds no code
    that shapes a result and is left out."""
    file = source_file(module)
    package = module.split(".")[:-1] if file.name != "__init__.py" else module.split(".")
    imported, from_imports = _import_statements(file.read_text())
    found = {name.split(".", 1)[1] for name in imported if name.startswith("paperlib.")}
    for level, name, aliases in from_imports:
        if level:  # relative: from . import x, from ..rl.agents import y
            parts = package[: len(package) - level + 1] + (name.split(".") if name else [])
        elif name.split(".")[0] == "paperlib":
            parts = name.split(".")[1:]
        else:
            continue
        for alias in aliases:  # `from paperlib.rl import agents` names a module; `import Agent`, a symbol
            sub = ".".join([*parts, alias])
            found.add(sub if source_file(sub) else ".".join(parts))
    return {m for m in found if m and source_file(m) and source_file(m).name != "__init__.py"} - {module}


@cache
def _import_statements(source: str) -> tuple[tuple[str, ...], tuple[tuple[int, str, tuple[str, ...]], ...]]:
    """The source's imports: the names of its `import` statements, and each `from` import as (level, module,
    names), module '' for `from . import x`. Parsed once per text, since a DAG fingerprints every run's
    closure; which names are modules is read from the files at each call."""
    imported, from_imports = [], []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            from_imports.append((node.level, node.module or "", tuple(a.name for a in node.names)))
        elif isinstance(node, ast.Import):
            imported += [a.name for a in node.names]
    return tuple(imported), tuple(from_imports)


def closure(modules) -> list[str]:
    """`modules` and every paperlib module they import, directly or not."""
    return list(_closure(tuple(sorted(modules)), _tree()))


def _tree() -> tuple:
    """paperlib's module files, each with its modification time and size: what an import closure can change
    with. Every run of a DAG asks for the closure of one of a few entry points, so it is found once per tree."""
    found = []
    for folder, _, names in os.walk(PACKAGE):
        for name in names:
            if name.endswith(".py"):
                st = os.stat(os.path.join(folder, name))
                found.append((folder, name, st.st_mtime_ns, st.st_size))
    return (str(PACKAGE), *sorted(found))


@cache
def _closure(modules: tuple[str, ...], tree: tuple) -> tuple[str, ...]:
    seen, todo = set(), list(modules)
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += sorted(local_imports(m))
    return tuple(sorted(seen))


@cache
def _normalised_source(module: str, mtime_ns: int) -> str:
    """The module's syntax tree without docstrings: comments, blank lines and docstrings are no change."""
    tree = ast.parse(source_file(module).read_text())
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
    found = _code(tuple(sorted(entry_modules)), _tree())  # once per tree, as the closure
    return dict(digest=found["digest"], modules=dict(found["modules"]))


@cache
def _code(entry_modules: tuple[str, ...], tree: tuple) -> dict:
    mods = [m for m in _closure(entry_modules, tree) if m not in BY_VALUE]
    per = {m: digest(_normalised_source(m, source_file(m).stat().st_mtime_ns)) for m in mods}
    return dict(digest=digest(per), modules=per)


def of_run(settings: dict, code_modules) -> dict:
    """settings + the digest of the code that trains the run: what a checkpoint, snapshot and Make target carry."""
    trained_by = code(code_modules)
    return dict(digest=digest([settings, trained_by["digest"]]), settings=settings, code=trained_by)


REPOSITORY = PACKAGE.parent


def is_input_file(key: str) -> bool:
    """Whether a fingerprint's code key is one of `inputs`' files (a notebook, the lock), not a module."""
    return key.startswith("notebooks/") or key == "environment.lock"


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
