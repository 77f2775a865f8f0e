"""``cntrain sweep``: --set parsing and argument errors, trial planning and skipping, aggregation
(default suite: no Ray, a few seconds), and a Ray Tune sweep killed with SIGKILL and restarted (slow:
starting a local Ray takes 20-60 s on the shared 2-core machine)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from cntrain.cli import main
from cntrain.experiments import load_experiment
from cntrain.experiments.common import MARKER, write_json
from cntrain.sweep import run_on_ray, run_trial
from cntrain.sweep_grid import parse_sets, plan
from cntrain.sweep_report import aggregate, table

TINY = ["max_steps=20", "eval_every=10", "n_val=20", "n_test=50", "hidden=[8]", "n_networks=2"]


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("cntrain: error: "), err
    return err


@pytest.mark.parametrize(("argv", "needle"), [
    (["sweep", "nope"], "unknown experiment 'nope'"),
    (["sweep", "griewank", "--set", "foo=1"], "unknown key 'foo'"),
    (["sweep", "griewank", "--set", "lr=abc"], "--set lr: 'abc' is not a valid float"),
    (["sweep", "griewank", "--set", "lr=-1"], "--lr must be a positive number"),
    (["sweep", "griewank", "--set", "selection=bogus"], "not one of random, best, ensemble"),
    (["sweep", "griewank", "--set", "seed=1,2"], "pass --seed"),
    (["sweep", "griewank", "--set", "lr"], "write KEY=V1,V2"),
    (["sweep", "griewank", "--seeds", "0"], "--seeds must be >= 1"),
    (["sweep", "griewank", "--concurrency", "-1"], "--concurrency must be >= 1"),
    (["sweep", "griewank", "--seeds", "x"], "invalid int value"),
])
def test_argument_errors_are_one_line(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
                                      tmp_path: Path, argv: list[str], needle: str) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # an import of ray would fail: none is needed to get here
    err = _one_line_error(capsys, [*argv, "--out", str(tmp_path / "s")])
    assert needle in err
    assert not (tmp_path / "s").exists()  # nothing written before the arguments are good


def test_unknown_key_lists_valid_keys(capsys: pytest.CaptureFixture[str]) -> None:
    err = _one_line_error(capsys, ["sweep", "griewank", "--set", "max-steps=5"])
    assert "valid keys: " in err and "max_steps" in err and "lr" in err and ", out" not in err


def test_missing_ray_is_one_line(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
                                 tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as if not installed
    err = _one_line_error(capsys, ["sweep", "griewank", "--set", *TINY, "--out", str(tmp_path / "s")])
    assert "cntrain sweep needs ray: pip install 'cntrain[ray]'" in err
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize(("argv", "hidden", "needle"), [
    (["reacher"], "mujoco", "cntrain reproduce reacher needs mujoco: pip install 'cntrain[mujoco]'"),
    (["pendulum", "--set", "methods=[cnt,sac]"], "stable_baselines3",
     "rows of cntrain reproduce pendulum needs stable-baselines3: pip install 'cntrain[paper]'"),
])
def test_an_extra_a_trial_needs_is_named_before_any_trial(capsys: pytest.CaptureFixture[str],
                                                          monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                          argv: list[str], hidden: str, needle: str) -> None:
    monkeypatch.setitem(sys.modules, hidden, None)  # as if the extra were not installed
    err = _one_line_error(capsys, ["sweep", *argv, "--out", str(tmp_path / "s")])
    assert needle in err
    assert not (tmp_path / "s").exists()


def test_set_values_follow_field_types() -> None:
    exp = load_experiment("griewank")
    grid = parse_sets(exp, ["hidden=[8,8],[4]", "patience=None,3", "max_steps=2e3", "lr=1e-3,3e-4",
                            "lr_schedule=cosine"])
    assert grid == {"hidden": [(8, 8), (4,)], "patience": [None, 3], "max_steps": [2000],
                    "lr": [0.001, 0.0003], "lr_schedule": ["cosine"]}
    for bad, needle in [("max_steps=2.5", "not a valid int"), ("lr=1e-3,0.001", "lists a value twice"),
                        ("hidden=[8,x]", "not a valid int")]:
        with pytest.raises(ValueError, match=needle):
            parse_sets(exp, [bad])


def _fake_results(cfg: object, rows: dict[str, dict[str, float]]) -> None:
    """A finished trial's folder as the experiment leaves it (marker, results.json with its config)."""
    out = Path(cfg.out)  # type: ignore[attr-defined]
    out.mkdir(parents=True)
    (out / MARKER).write_text("x")
    write_json(out / "results.json", {"config": cfg, "rows": rows, "metric": "error", "unit": "u"})


def test_plan_skip_and_aggregate(tmp_path: Path) -> None:
    exp = load_experiment("griewank")
    grid = parse_sets(exp, ["lr=1e-3,3e-4", *TINY])
    out = tmp_path / "sweep"
    trials = plan(exp, "quick", 2, 0, grid, out)
    assert [t.status for t in trials] == ["new"] * 4
    first = trials[0]
    assert first.name == ("lr=0.001,max_steps=20,eval_every=10,n_val=20,n_test=50,hidden=[8],n_networks=2"
                          "-seed0")
    assert first.cfg.out == (out / "trials" / first.name).absolute() and first.cfg.seeds == 1
    assert (first.cfg.lr, first.cfg.max_steps, first.cfg.hidden, first.cfg.quiet) == (1e-3, 20, (8,), True)
    run_trial("griewank", first.cfg)  # what a Tune worker runs: the experiment, in this process
    real = json.loads((Path(first.cfg.out) / "results.json").read_text())["rows"]
    assert set(real) == {"phi", "theta1", "theta2"}
    _fake_results(trials[1].cfg, {"phi": {"mean": 0.5, "std": 9.0}, "theta1": {"mean": 0.2},
                                  "theta2": {"mean": 0.4}})
    _fake_results(trials[2].cfg, {"phi": {"mean": 0.7}, "theta1": {"mean": 0.1}, "theta2": {"mean": 0.2}})
    again = plan(exp, "quick", 2, 0, grid, out)
    assert [t.status for t in again] == ["finished", "finished", "finished", "new"]
    last = Path(again[3].cfg.out)
    last.mkdir(parents=True)
    (last / MARKER).write_text("x")
    assert plan(exp, "quick", 2, 0, grid, out)[3].status == "restart"  # an unfinished cntrain folder
    (last / "checkpoints").mkdir()
    (last / "checkpoints" / "cnt_seed1.pt").write_text("x")
    write_json(last / "config.json", again[3].cfg)
    assert plan(exp, "quick", 2, 0, grid, out)[3].status == "resume"  # its checkpoints, same config
    shutil.rmtree(last)
    last.mkdir()
    (last / "mine.txt").write_text("not cntrain's")
    with pytest.raises(ValueError, match="not written by cntrain"):
        plan(exp, "quick", 2, 0, grid, out)
    shutil.rmtree(last)
    with pytest.raises(ValueError, match=r"trial of other settings: budget \(was 'quick', now 'paper'\)"):
        plan(exp, "paper", 2, 0, grid, out)  # a finished trial of other settings is never replaced

    agg = aggregate(again, "theta*.mean", "min")
    s1, s2 = agg["settings"].values()
    assert s1["complete"] and not s2["complete"]
    assert s1["rows"]["phi"]["mean"]["per_seed"] == [real["phi"]["mean"], 0.5]
    assert s1["rows"]["phi"]["std"]["n"] == 2 and "seeds" not in s1["rows"]["phi"]
    cnt = (real["theta1"]["mean"] + real["theta2"]["mean"]) / 2
    assert s1["objective"]["per_seed"] == pytest.approx([cnt, 0.3])
    assert s2["objective"] == {"mean": pytest.approx(0.15), "std": None, "n": 1,
                               "per_seed": [pytest.approx(0.15)]}
    assert agg["best"] == again[0].setting  # the incomplete setting is not ranked, though lower
    text = table("griewank", "quick", [0, 1], grid, agg)
    assert "| lr=0.001 **(best)** | 2/2 |" in text and "| lr=0.0003 | 1/2 | 0.7 | 0.1 | 0.2 | 0.15 |" in text
    assert "Best setting: lr=0.001 (" in text and "every trial: max_steps=20" in text
    assert aggregate(again, "theta*.mean", "max")["best"] == again[0].setting
    assert aggregate(again, "nothing.mean", "min")["best"] is None


@pytest.mark.slow  # a local Ray and one Tune trial
def test_a_sweep_in_process_leaves_ctrl_c_as_it_was(tmp_path: Path) -> None:
    exp = load_experiment("griewank")
    out = tmp_path / "sweep"
    trials = plan(exp, "quick", 1, 0, parse_sets(exp, ["lr=1e-3", *TINY]), out)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGUSR1)
    assert run_on_ray("griewank", trials, out, 1, lambda line: None) == {}
    assert (Path(trials[0].cfg.out) / "results.json").exists()
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGUSR1)) == before  # Tune's are gone


def _sweep_cmd(out: Path) -> list[str]:
    return [sys.executable, "-m", "cntrain.cli", "sweep", "griewank", "--budget", "quick", "--seeds", "2",
            "--set", "lr=1e-3,3e-4", *TINY, "--out", str(out), "--concurrency", "1"]


def _descendants(pid: int) -> list[int]:
    """Processes below ``pid`` (from /proc; Ray's workers start their own sessions)."""
    parent: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
    found, todo = [], [pid]
    while todo:
        kids = [c for c, p in parent.items() if p == todo[-1]]
        todo.pop()
        found += kids
        todo += kids
    return found


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"  # a zombie
    except OSError:
        return True


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds Ray's processes in /proc")
def test_killed_sweep_restarts_only_unfinished_trials(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    log = (tmp_path / "first.err").open("w")
    proc = subprocess.Popen(_sweep_cmd(out), stdout=subprocess.DEVNULL, stderr=log, env=env)
    deadline = time.monotonic() + 300
    started: list[int] = []
    try:
        while not (done := list(out.glob("trials/*/results.json"))):  # synchronised on the files
            assert proc.poll() is None, (tmp_path / "first.err").read_text()
            assert time.monotonic() < deadline, "no trial finished in 300 s"
            time.sleep(0.05)
        started = _descendants(proc.pid)  # Ray's processes, the running trial's worker among them
        os.kill(proc.pid, signal.SIGKILL)  # kill -9 the sweep as soon as its first trial is done
        proc.wait()
    finally:
        proc.kill()
        for pid in started:  # then what it started, so that no dying worker races the restart
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    while not all(_gone(pid) for pid in started):
        assert time.monotonic() < deadline + 60, "Ray's processes outlived SIGKILL"
        time.sleep(0.05)
    assert proc.returncode == -signal.SIGKILL
    for session in Path(tempfile.gettempdir()).glob(f"cntrain-ray-*/session_*_{proc.pid}"):
        shutil.rmtree(session.parent)  # the killed sweep's Ray temp dir (a finished sweep removes its own)
    first = done[0]
    before = os.stat(first)
    assert not (out / "sweep.json").exists()  # killed before the end

    rerun = subprocess.run(_sweep_cmd(out), capture_output=True, text=True, env=env, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    after = os.stat(first)
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)  # not rerun
    name = first.parent.name
    assert f"trial {name}: skipped (finished" in rerun.stderr
    summary = json.loads((out / "sweep.json").read_text())
    assert name in summary["skipped"] and name not in summary["ran"]
    assert len(summary["ran"]) + len(summary["skipped"]) == 4 and not summary["unfinished"]
    assert len(list(out.glob("trials/*/results.json"))) == 4
    assert summary["best"] in summary["settings"] and "Best setting: lr=" in (out / "table.md").read_text()
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "ray", "sweep.json", "sweep.log", "table.md",
                                                     "trials"]
