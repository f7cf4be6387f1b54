"""The benchmark scripts refuse bad input up front, and learning.py's comparison runs end to end at tiny."""

import dataclasses
import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import arithmetic  # noqa: E402
import batched_speed  # noqa: E402
import bench  # noqa: E402
import env_step  # noqa: E402
import learning  # noqa: E402
import make_startup  # noqa: E402
import matmul_ceiling  # noqa: E402
import matmul_peak  # noqa: E402
import optimisation_paths  # noqa: E402
import update_throughput  # noqa: E402

from paperlib.rl import hardware  # noqa: E402


@pytest.mark.parametrize(
    "main, argv, says",
    [
        (bench.main, ["--paths", "plain,warp"], "unknown path 'warp'"),
        (bench.main, ["--sizes", "huge"], "unknown size 'huge'"),
        (learning.main, ["--paths", "warp"], "unknown path 'warp'"),
        (learning.main, ["--profile", "huge"], "unknown profile 'huge'"),
        (learning.main, ["--seeds", "3"], "at least two distinct seeds"),
        (learning.main, ["--reference", "batched"], "--reference must be a path of single runs"),
        (learning.main, ["--reference", "warp"], "unknown path 'warp'"),
        (arithmetic.main, ["--profile", "huge"], "unknown profile 'huge'"),
        (arithmetic.main, ["--task", "walker_fly"], "unknown task 'walker_fly'"),
        (env_step.main, ["--tasks", "walker_run", "walker_fly"], "unknown task 'walker_fly'; valid tasks: walker_"),
        (env_step.main, ["--fps", "0"], "--fps above 0"),
        (make_startup.main, ["--profiles", "tiny", "huge"], "unknown profile 'huge'; valid profiles: tiny"),
        (batched_speed.main, ["--profile", "huge"], "unknown profile 'huge'"),
        (batched_speed.main, ["--members", "1,0"], "member counts must be at least 1"),
        (batched_speed.main, ["--loop-frames", "500", "--loop-seed-frames", "500"], "--loop-seed-frames must be"),
        (batched_speed.main, ["--profile", "paper"], "computes in bf16; batched runs are fp32"),
    ],
)
def test_bad_arguments_are_refused_with_the_valid_choices(main, argv, says, capsys):
    with pytest.raises((SystemExit, ValueError)) as e:
        main(argv + ["--out", "/nonexistent/never-written.json"])
    assert says in (capsys.readouterr().err + str(e.value))


def test_learning_without_a_snapshot_names_the_make_target(tmp_path, capsys):
    with pytest.raises(SystemExit):
        learning.main(["--profile", "tiny", "--build", str(tmp_path)])
    err = capsys.readouterr().err
    assert "does not exist" in err and "make pretrain-walker PROFILE=tiny" in err


def test_learning_refuses_a_path_whose_settings_the_snapshot_was_not_pretrained_under(tiny_build, capsys):
    with pytest.raises(SystemExit):  # `compiled` turns torch.compile on; tiny's snapshot was pretrained without it
        learning.main(["--profile", "tiny", "--build", str(tiny_build), "--paths", "plain,compiled"])
    err = capsys.readouterr().err
    assert "path 'compiled' fine-tunes with other agent settings" in err and "--reference optimised" in err


def test_learning_compares_each_path_with_plain(tiny_build, tmp_path):
    out = tmp_path / "learning.json"
    result = learning.main(
        [
            "--profile",
            "tiny",
            "--build",
            str(tiny_build),
            "--paths",
            "plain,optimised,batched",
            "--seeds",
            "0,1",
            "--jobs",
            "2",
            "--out",
            str(out),
        ]
    )
    assert json.loads(out.read_text())["summary"] == result["summary"]
    runs = {(r["path"], r["seed"]): r["final_return"] for r in result["runs"]}
    assert set(runs) == {(p, s) for p in ("plain", "optimised", "batched") for s in (0, 1)}
    # tiny sets no optimisation knob, so `optimised` is `plain`: same seed, one thread each -> same returns
    assert all(runs["optimised", s] == runs["plain", s] for s in (0, 1))
    assert runs["plain", 0] != runs["plain", 1]  # the seeds do differ
    assert result["summary"]["optimised"]["learns_the_same"] is True
    assert result["summary"]["batched"]["n"] == 2  # both seeds as members of one run, compared with plain
    assert runs["batched", 0] != runs["batched", 1]  # two members, each its own seed's run


def test_learning_tells_a_path_that_learns_less_from_one_within_the_noise():
    rows = [
        dict(path=p, seed=seed, final_return=base + 10 * seed)
        for p, base in (("plain", 500.0), ("level", 505.0), ("worse", 300.0))
        for seed in (0, 1)
    ]
    summary = learning.summarise(rows, ["plain", "level", "worse"])
    assert summary["plain"]["learns_the_same"] is None and summary["plain"]["se"] == pytest.approx(5.0)
    assert summary["level"]["learns_the_same"] is True  # +5, 0.7 combined s.e.
    assert summary["worse"]["learns_the_same"] is False and summary["worse"]["diff_vs_reference"] == -200.0


def test_peak_is_the_fastest_matmul_seen_in_the_run():
    """A peak measured in a slow minute would overstate every '% of peak': the start, the end and
    (for bf16, the probes' dtype) the speed probes all count."""
    start = {"fp32": {"1024": 300.0}, "bf16": {"1024": 700.0}}
    end = {"fp32": {"1024": 310.0}, "bf16": {"1024": 650.0}}
    peak = matmul_peak.combine_peaks(start, end, probes=[1200.0, 900.0])
    assert peak["fp32"]["peak_gflops"] == 310.0
    assert peak["bf16"]["peak_gflops"] == 1200.0
    assert peak["bf16"]["gflops_by_n_start"] == {"1024": 700.0}
    # where bf16 is not native the probes run in fp32 and count for the fp32 peak, and there is no bf16 peak
    peak = matmul_peak.combine_peaks({"fp32": start["fp32"]}, {"fp32": end["fp32"]}, [400.0], probe_dtype="fp32")
    assert set(peak) == {"fp32"} and peak["fp32"]["peak_gflops"] == 400.0


def test_quick_bench_reports_every_figure(tmp_path):
    out = tmp_path / "bench.json"
    result = bench.main(["--quick", "--no-loop", "--sizes", "small", "--out", str(out)])
    assert json.loads(out.read_text())["peak"] == result["peak"]
    rows = {(r["phase"], r["path"]): r for r in result["updates"]}
    assert set(rows) == {(ph, p) for ph in ("pretrain", "finetune") for p in ("plain", "optimised")}
    for r in rows.values():
        assert r["flops_check_ok"] and r["ms_best"] <= r["ms_per_update"] and r["probe_gflops"] > 0
        if result["bf16_skipped"]:  # a CPU that only emulates bf16: no bf16 peak, no share of it
            assert "bf16" not in result["peak"] and r["pct_bf16_peak"] is None
        else:
            assert r["pct_bf16_peak"] == pytest.approx(
                100 * r["gflops_achieved"] / result["peak"]["bf16"]["peak_gflops"], abs=0.01
            )
        assert r["matmuls"] > 0 and 0 < r["matmul_ms"] and r["gflops_ceiling"] > 0 and r["speedup_ceiling"] > 0
        assert r["matmul_share"] == pytest.approx(r["matmul_ms"] / r["ms_per_update"], abs=2e-3)
    assert {(r["phase"], r["hidden"], r["batch"]) for r in result["fixed_cost"]} == {
        ("pretrain", update_throughput.FIXED_COST_WIDTH, update_throughput.FIXED_COST_WIDTH),
        ("finetune", update_throughput.FIXED_COST_WIDTH, update_throughput.FIXED_COST_WIDTH),
    }


@pytest.mark.parametrize("phase,matmuls", [("pretrain", 36), ("finetune", 28)])
def test_recorded_matmuls_are_the_counted_linears_plus_the_block_diagonal_heads(phase, matmuls):
    """The dispatch-level record of one update (what the matmul ceiling replays) and the count from
    the nn.Linear shapes agree: they differ by the twin heads' block-diagonal output matmul alone,
    2·B·(2H)·2 FLOPs per product, in 6 products (target forward; critic forward, weight and input
    gradient; actor loss's critic forward and input gradient)."""
    cfg = dataclasses.replace(optimisation_paths.path_config("small", "plain"), hidden_dim=32, batch_size=16)
    agent = optimisation_paths.make_agent(cfg, phase, torch.device("cpu"))
    batch = optimisation_paths.make_batch(agent, 16, torch.device("cpu"))
    calls = matmul_ceiling.record_matmuls(cfg, phase, batch, torch.device("cpu"))
    assert len(calls) == matmuls
    counted = update_throughput.count_update_flops(agent, 16)["total"]
    assert matmul_ceiling.dispatched_matmul_flops(calls) == counted + 6 * 2 * 16 * (2 * 32) * 2
    matmul_ceiling.matmul_replay(calls, torch.device("cpu"))()  # every recorded call replays


def test_the_loop_without_the_simulator_is_refused_up_front(monkeypatch, tmp_path, capsys):
    """As on a GPU image without dm_control: the loop is refused before any timing, --no-loop named."""
    import paperlib.experiment

    monkeypatch.delattr(paperlib.experiment, "training", raising=False)
    monkeypatch.setitem(sys.modules, "paperlib.experiment.training", None)
    with pytest.raises(SystemExit):
        bench.main(["--quick", "--out", str(tmp_path / "b.json")])
    err = capsys.readouterr().err
    assert "--no-loop" in err and "paperlib.experiment.training" in err
    assert not (tmp_path / "b.json").exists()


def _bench_without_timing(monkeypatch, flags: set[str]) -> list[torch.dtype]:
    """bench.main on a CPU with these `flags`, its timed parts stubbed: every matmul of the peaks and
    speed probes is recorded (its dtype, returned) and not run; the update rows are made up, each with a
    real call of the speed probe; no fixed-cost rows, no idle sampling."""
    monkeypatch.setattr(hardware, "cpu_flags", lambda: set(flags))
    dtypes = []

    def matmul_gflops(n, dtype, device, seconds, warmup):
        dtypes.append(dtype)
        return {torch.float32: 90.0, torch.bfloat16: 400.0}[dtype] + n / 1024

    def update_rows(sizes, paths, device, args, skip=()):
        return [
            dict(
                size=size,
                phase=phase,
                path=p,
                knobs={},
                hidden=256,
                batch=256,
                first_update_s=0.1,
                ms_per_update=10.0,
                ms_best=9.0,
                flops_per_update=10**9,
                flops_hook_check=10**9,
                flops_check_ok=True,
                gflops_achieved=45.0,
                speedup=1.0,
                speedup_best=1.0,
                cpu_others=0.0,
                probe_gflops=matmul_peak.speed_probe(device),
                matmuls=36,
                flops_dispatched_matmuls=10**9,
                matmul_ms=5.0,
                matmul_share=0.5,
                gflops_ceiling=200.0,
                speedup_ceiling=2.0,
            )
            for size in sizes
            for phase in ("pretrain", "finetune")
            for p in paths
            if (size, p) not in skip
        ]

    monkeypatch.setattr(matmul_peak, "matmul_gflops", matmul_gflops)
    monkeypatch.setattr(bench, "resolve_device", lambda: "cpu")
    monkeypatch.setattr(bench, "update_rows", update_rows)
    monkeypatch.setattr(bench, "fixed_cost_rows", lambda *a, **k: [])
    monkeypatch.setattr(bench, "cpu_busy_elsewhere", lambda: 0.0)
    return dtypes


def test_bench_measures_bf16_where_the_cpu_computes_it_natively(monkeypatch, tmp_path, capsys):
    dtypes = _bench_without_timing(monkeypatch, {"avx2", "amx_bf16"})
    out = tmp_path / "bench.json"
    result = bench.main(["--quick", "--no-loop", "--sizes", "paper,small", "--out", str(out)])
    assert torch.bfloat16 in dtypes and torch.float32 in dtypes
    assert result["bf16_skipped"] is None and result["probe_dtype"] == "bf16" and result["updates_skipped"] == []
    assert result["peak"]["bf16"]["peak_gflops"] == 401.0 and result["peak"]["fp32"]["peak_gflops"] == 91.0
    assert {(r["size"], r["path"]) for r in result["updates"]} == {
        (s, p) for s in ("paper", "small") for p in ("plain", "optimised")
    }  # paper's optimised computes in bf16: native here, so it runs
    for r in result["updates"]:
        assert r["probe_gflops"] == 401.0
        assert r["pct_bf16_peak"] == pytest.approx(100 * 45.0 / 401.0, abs=0.01)
        assert r["ceiling_pct_bf16_peak"] == pytest.approx(100 * 200.0 / 401.0, abs=0.01)
    assert json.loads(out.read_text())["peak"] == result["peak"]
    text = capsys.readouterr().out
    assert "not measured" not in text and "probe = bf16 GFLOP/s" in text and "—" not in text


def test_bench_skips_bf16_where_the_cpu_only_emulates_it(monkeypatch, tmp_path, capsys):
    """No bf16 matmul is ever run: the peaks are fp32 alone, the probe runs in fp32, paper's optimised
    (bf16 through its profile) is skipped, and the report and the record say why."""
    dtypes = _bench_without_timing(monkeypatch, {"avx2", "fma"})
    out = tmp_path / "bench.json"
    result = bench.main(["--quick", "--no-loop", "--sizes", "paper,small", "--out", str(out)])
    assert dtypes and set(dtypes) == {torch.float32}
    assert set(result["peak"]) == {"fp32"} and result["peak"]["fp32"]["peak_gflops"] == 91.0
    assert result["probe_dtype"] == "fp32" and "only emulates" in result["bf16_skipped"]
    assert [(r["size"], r["path"]) for r in result["updates_skipped"]] == [("paper", "optimised")]
    assert {(r["size"], r["path"]) for r in result["updates"]} == {
        ("paper", "plain"),
        ("small", "plain"),
        ("small", "optimised"),
    }
    for r in result["updates"]:
        assert r["pct_bf16_peak"] is None and r["ceiling_pct_bf16_peak"] is None
        assert r["pct_fp32_peak"] == pytest.approx(100 * 45.0 / 91.0, abs=0.01)
    record = json.loads(out.read_text())
    assert record["bf16_skipped"] == result["bf16_skipped"] and "bf16" not in record["peak"]
    text = capsys.readouterr().out
    assert (
        "bf16: not measured: this CPU only emulates it (none of its flags is amx_bf16 or avx512_bf16), "
        "about 100x slower than fp32" in text
    )
    assert "probe = fp32 GFLOP/s" in text and "paper optimised: not measured: its agent computes in bf16" in text
    assert "—" in text  # the % of bf16 peak columns


def test_the_bf16_path_is_refused_up_front_where_the_cpu_only_emulates_it(monkeypatch, tmp_path, capsys):
    dtypes = _bench_without_timing(monkeypatch, {"avx2"})
    with pytest.raises(SystemExit):
        bench.main(["--paths", "plain,bf16", "--no-loop", "--out", str(tmp_path / "b.json")])
    err = capsys.readouterr().err
    assert "'bf16' computes in bf16, and this CPU only emulates it" in err
    assert "--paths of plain, optimised, compiled, fp32, graphed" in err
    assert dtypes == [] and not (tmp_path / "b.json").exists()  # before any timing


def test_learning_refuses_a_bf16_path_where_bf16_is_emulated(monkeypatch, capsys):
    monkeypatch.setattr(learning, "bf16_not_native", lambda device: "this CPU only emulates it")
    with pytest.raises(SystemExit):
        learning.main(["--profile", "tiny", "--paths", "plain,bf16", "--out", "/nonexistent/never-written.json"])
    assert "path 'bf16' computes in bf16, and this CPU only emulates it" in capsys.readouterr().err


def test_batched_speed_times_every_member_count_and_both_kinds_of_loop(tmp_path):
    out = tmp_path / "b.json"
    argv = ["--profile", "tiny", "--members", "1,3", "--rounds", "1", "--calls", "1", "--loop-members", "2",
            "--loop-frames", "300", "--loop-seed-frames", "100", "--out", str(out)]  # fmt: skip
    result = batched_speed.main(argv)
    assert json.loads(out.read_text())["profile"] == "tiny"
    assert [(r["phase"], r["kind"], r["members"]) for r in result["update"]] == [
        (phase, kind, n)
        for phase in ("pretrain", "finetune")
        for kind, n in (("single", 1), ("batched", 1), ("batched", 3))
    ]
    assert all(r["ms_per_member_update"] > 0 for r in result["update"])
    assert [r["kind"] for r in result["loop"]] == ["single", "batched"]
    assert all(r["vs_urlb"] is None for r in result["loop"])  # URLB was measured at width 256, tiny is 32
