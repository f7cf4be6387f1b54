"""The benchmark scripts refuse bad input up front, and learning.py's comparison runs end to end at tiny."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench  # noqa: E402
import learning  # noqa: E402


@pytest.mark.parametrize("main, argv, says", [
    (bench.main, ["--paths", "plain,warp"], "unknown path 'warp'"),
    (bench.main, ["--sizes", "huge"], "unknown size 'huge'"),
    (learning.main, ["--paths", "warp"], "unknown path 'warp'"),
    (learning.main, ["--profile", "huge"], "unknown profile 'huge'"),
    (learning.main, ["--seeds", "3"], "at least two distinct seeds"),
])
def test_bad_arguments_are_refused_with_the_valid_choices(main, argv, says, capsys):
    with pytest.raises((SystemExit, ValueError)) as e:
        main(argv + ["--out", "/nonexistent/never-written.json"])
    assert says in (capsys.readouterr().err + str(e.value))


def test_learning_without_a_snapshot_names_the_make_target(tmp_path, capsys):
    with pytest.raises(SystemExit):
        learning.main(["--profile", "tiny", "--build", str(tmp_path)])
    err = capsys.readouterr().err
    assert "does not exist" in err and "make pretrain-walker PROFILE=tiny" in err


def test_learning_compares_each_path_with_plain(tiny_build, tmp_path):
    out = tmp_path / "learning.json"
    result = learning.main(["--profile", "tiny", "--build", str(tiny_build), "--paths", "plain,optimised",
                            "--seeds", "0,1", "--jobs", "2", "--out", str(out)])
    assert json.loads(out.read_text())["summary"] == result["summary"]
    runs = {(r["path"], r["seed"]): r["final_return"] for r in result["runs"]}
    assert set(runs) == {(p, s) for p in ("plain", "optimised") for s in (0, 1)}
    # tiny sets no optimisation knob, so `optimised` is `plain`: same seed, one thread each -> same returns
    assert all(runs["optimised", s] == runs["plain", s] for s in (0, 1))
    assert runs["plain", 0] != runs["plain", 1]  # the seeds do differ
    assert result["summary"]["optimised"]["learns_the_same"] is True
