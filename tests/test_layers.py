"""The package's layers: rl < experiment < pipeline < reporting < commands, each importing only those below it,
and a run's fingerprint closure holding only what shapes its result."""

import ast
from pathlib import Path

import pytest

from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import fingerprint
from paperlib.pipeline.runs import ContrastiveRun, FinetuneRun, PretrainRun

PACKAGE = Path(fingerprint.PACKAGE)
LAYERS = ("rl", "experiment", "pipeline", "reporting", "commands")


def modules() -> list[str]:
    """Every module of paperlib as a dotted name below it ('rl.agents'), packages' __init__ aside."""
    return sorted(
        ".".join(p.relative_to(PACKAGE).with_suffix("").parts) for p in PACKAGE.rglob("*.py") if p.name != "__init__.py"
    )


GRAPH = {m: fingerprint.local_imports(m) for m in modules()}


def layer(module: str) -> int:
    return LAYERS.index(module.split(".")[0])


def test_every_module_lives_in_a_layer_and_says_its_job_in_one_line():
    assert {m.split(".")[0] for m in GRAPH} == set(LAYERS), "no module outside the layers"
    for m in GRAPH:
        doc = ast.get_docstring(ast.parse(fingerprint.source_file(m).read_text()))
        assert doc and len(doc.splitlines()[0]) > 10, f"{m}: a docstring whose first line says what it is for"


def test_the_graph_has_its_edges():
    # a check that reads no edge would pass any layout: these are known imports, lazy ones included
    assert {"rl.networks", "rl.fusion"} <= GRAPH["rl.agents"]
    assert "experiment.training" in GRAPH["experiment.finetuning"]
    assert {"experiment.pretraining", "experiment.finetuning"} <= GRAPH["pipeline.runs"]
    assert "reporting.registry" in GRAPH["commands.dag"]


def test_no_layer_imports_a_layer_above_it():
    upward = [f"{m} imports {n}" for m, deps in GRAPH.items() for n in deps if layer(n) > layer(m)]
    assert not upward, "\n".join(upward)


def test_the_rl_core_imports_nothing_of_paperlib_outside_itself():
    outside = [
        f"{m} imports {n}" for m, deps in GRAPH.items() if m.startswith("rl.") for n in deps if not n.startswith("rl.")
    ]
    assert not outside, "\n".join(outside)


def test_no_import_circle():
    def visit(m, path):
        assert m not in path, "import circle: " + " -> ".join([*path[path.index(m) :], m])
        for n in sorted(GRAPH.get(m, ())):
            visit(n, [*path, m])

    for m in GRAPH:
        visit(m, [])


@pytest.mark.parametrize(
    "run",
    [PretrainRun("walker", 0), FinetuneRun.of("walker_run", "same", 0, "tiny"), ContrastiveRun("walker", "nce", 0)],
    ids=lambda r: r.name.split()[0],
)
def test_a_runs_fingerprint_holds_only_the_learning_and_the_run_it_makes(run):
    # what shapes a result: the RL core and the experiment's loop; not how the pipeline writes, names or
    # digests a run's files (an edit to a write or path helper leaves every run current)
    code = set(run.fingerprint(get_profile("tiny"))["code"]["modules"])
    modules_ = {m for m in code if not m.startswith(("notebooks/", "environment.lock"))}
    assert {"experiment.training", "rl.agents", "rl.replay"} <= modules_
    assert all(m.split(".")[0] in ("rl", "experiment") for m in modules_), sorted(modules_)
    assert not modules_ & fingerprint.BY_VALUE, "the settings carry these by value"
    assert {"pipeline.outputs", "pipeline.paths", "pipeline.fingerprint"}.isdisjoint(modules_)


def test_the_notebooks_names_are_the_layers_modules():
    import paperlib
    from paperlib import diagnostics, plots, runs  # as the run notebooks import them
    from paperlib.pipeline import runs as pipeline_runs

    assert runs is pipeline_runs and plots.__name__ == "paperlib.reporting.plots"
    assert diagnostics.__name__ == "paperlib.reporting.diagnostics"
    with pytest.raises(AttributeError, match="no attribute 'training'"):
        paperlib.training  # noqa: B018


def test_adoption_runs_a_trees_own_code_and_refuses_a_script_that_reached_the_checkouts(tmp_path):
    # a tree of another layout lacks the checkout's modules; the editable install would serve them from the
    # checkout, and a check would compare the new code with itself
    from paperlib.commands import adopt

    (tmp_path / "paperlib").mkdir()
    (tmp_path / "paperlib" / "__init__.py").write_text('"""A tree without the layers."""\n')
    own = "import sys, pathlib, paperlib\n"
    assert adopt._python(tmp_path, own + adopt._OWN_CODE_ONLY + "print('ok')\n") == "ok"
    with pytest.raises(adopt.Refused, match=r"outside the tree .*rl/skills\.py"):
        adopt._python(tmp_path, own + "import paperlib.rl.skills\n" + adopt._OWN_CODE_ONLY)


def test_an_import_added_in_this_process_is_in_the_closure_at_once(tmp_path, monkeypatch):
    # the imports are cached by source: an edited module must be read again, not served from the cache
    monkeypatch.setattr(fingerprint, "PACKAGE", tmp_path)
    (tmp_path / "rl").mkdir()
    for name in ("a", "b", "c"):
        (tmp_path / "rl" / f"{name}.py").write_text('"""A module."""\n')
    (tmp_path / "rl" / "a.py").write_text("from paperlib.rl import b\n")
    assert fingerprint.closure(["rl.a"]) == ["rl.a", "rl.b"]
    (tmp_path / "rl" / "a.py").write_text(
        "from paperlib.rl import b\n\n\ndef later():\n    from paperlib.rl import c\n"
    )
    assert fingerprint.closure(["rl.a"]) == ["rl.a", "rl.b", "rl.c"]


def test_a_module_created_after_its_import_was_read_is_in_the_closure(tmp_path, monkeypatch):
    # only the parse is cached: whether an imported name is a module is read from the files each time
    monkeypatch.setattr(fingerprint, "PACKAGE", tmp_path)
    (tmp_path / "rl").mkdir()
    (tmp_path / "rl" / "a.py").write_text("from paperlib.rl import d\n")
    assert fingerprint.closure(["rl.a"]) == ["rl.a"]
    (tmp_path / "rl" / "d.py").write_text('"""A module."""\n')
    assert fingerprint.closure(["rl.a"]) == ["rl.a", "rl.d"]


def test_a_method_parts_digest_holds_the_helpers_it_calls(tmp_path, monkeypatch):
    """`experiment.methods` is fingerprinted by its parts' sources: a helper that a start calls is part of that
    start's digest (so editing it makes the start's runs stale), and a function it does not call is not."""
    import importlib
    import sys

    from paperlib.experiment.methods import _source_digest

    module = tmp_path / "method_parts.py"
    helper = "def helper(agent):\n    return {}\n"
    rest = "def start(agent):\n    return helper(agent)\n\n\ndef other(agent):\n    return None\n"
    module.write_text(helper + "\n\n" + rest)
    monkeypatch.syspath_prepend(str(tmp_path))
    parts = importlib.import_module("method_parts")
    before = _source_digest(parts.start), _source_digest(parts.other)
    module.write_text(helper.replace("{}", "{'changed': True}") + "\n\n" + rest)
    parts = importlib.reload(parts)
    after = _source_digest(parts.start), _source_digest(parts.other)
    sys.modules.pop("method_parts")
    assert after[0] != before[0], "a helper's change left the digest of the start that calls it as it was"
    assert after[1] == before[1], "a helper's change moved the digest of a part that does not call it"


def test_a_fine_tunings_settings_are_read_anew_when_a_part_of_its_method_is_edited(tmp_path, monkeypatch):
    """A DAG reads each fine-tuning's settings once per version of its method's files (the parts' sources are
    most of the time it takes to write): an edit to a part's file is seen at once, as before any cache, and a
    caller that changes the settings it got does not change the next caller's."""
    import dataclasses
    import importlib
    import sys

    from paperlib.experiment.methods import METHODS

    module = tmp_path / "edited_parts.py"
    module.write_text("def start(agent, snapshot):\n    return None\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    parts = importlib.import_module("edited_parts")
    monkeypatch.setitem(METHODS, "edited", dataclasses.replace(METHODS["same"], name="edited", start_from=parts.start))
    run, profile = FinetuneRun("walker_run", "edited", 0, 1000, 1000), get_profile("tiny")
    first = run.run_settings(profile)
    first["method"]["start_from"] = "tampered"
    assert run.run_settings(profile) != first, "a caller's change to the settings reached the next caller"
    before = run.run_settings(profile)["method"]["start_from"]
    module.write_text("def start(agent, snapshot):\n    return {'changed': True}\n")  # same function object
    after = run.run_settings(profile)["method"]["start_from"]
    # a profile rebuilt from JSON (as make adopt's checks build theirs) holds lists and cannot key a cache
    listed = run.run_settings(dataclasses.replace(profile, seeds=list(profile.seeds)))["method"]["start_from"]
    sys.modules.pop("edited_parts")
    assert after != before, "an edit to a method part's file left its fine-tunings' settings as they were"
    assert listed == after
