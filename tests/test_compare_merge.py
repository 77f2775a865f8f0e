"""``cntrain compare-merge``: seeds and methods run apart give the table one run gives; what cannot
be merged is refused with one line."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import pytest

from cntrain.cli import main as cli
from cntrain.compare import main as compare
from cntrain.compare_merge import merge
from cntrain.compare_report import results
from cntrain.experiments.common import write_json

TINY = ["arm", "--budget-evals", str(64 * 32), "--points", "2", "--n-val", "50", "--quiet"]


def _run(out: Path, *extra: str) -> Path:
    assert compare([*TINY, *extra, "--out", str(out)]) == 0
    return out


def _read(folder: Path) -> dict[str, Any]:
    return json.loads((folder / "results.json").read_text())


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One run of two methods on seeds 0-1, and the same split three ways: seed 0 of both, seed 1 of
    each method alone."""
    tmp = tmp_path_factory.mktemp("merge")
    return {
        "both": _run(tmp / "both", "--methods", "cnt,reinforce", "--seeds", "2"),
        "s0": _run(tmp / "s0", "--methods", "cnt,reinforce", "--seeds", "1"),
        "s1cnt": _run(tmp / "s1cnt", "--methods", "cnt", "--seed", "1", "--seeds", "1"),
        "s1rf": _run(tmp / "s1rf", "--methods", "reinforce", "--seed", "1", "--seeds", "1"),
    }


def test_seeds_and_methods_run_apart_merge_into_the_one_runs_table(runs: dict[str, Path],
                                                                   tmp_path: Path) -> None:
    out = tmp_path / "merged"
    # seed 1 first: rows are ordered by seed, whatever the order of the folders
    folders = [str(runs[k]) for k in ("s1cnt", "s0", "s1rf")]
    assert cli(["compare-merge", *folders, "--out", str(out)]) == 0
    one, merged = _read(runs["both"]), _read(out)
    assert list(merged["rows"]) == ["cnt", "reinforce"]
    for m in ("cnt", "reinforce"):
        a, b = one["rows"][m], merged["rows"][m]
        assert b["seeds"] == a["seeds"] == [0, 1]
        for key in ("final", "per_seed", "evals", "curve", "band", "best_val", "settings", "info"):
            assert b[key] == a[key], (m, key)
        assert [[[e, v] for e, _, v in c] for c in b["seed_curves"]] == \
            [[[e, v] for e, _, v in c] for c in a["seed_curves"]]  # wall seconds differ run to run
        parts = [_read(runs["s0"])["rows"][m], _read(runs["s1cnt" if m == "cnt" else "s1rf"])["rows"][m]]
        assert b["seed_wall_s"] == [r["seed_wall_s"][0] for r in parts]  # each seed keeps its own seconds
        assert b["seed_curves"] == [r["seed_curves"][0] for r in parts]
        assert b["wall_s"] == pytest.approx(sum(b["seed_wall_s"]) / 2)
        assert b["curve_wall"] == [[pytest.approx((c0[1] + c1[1]) / 2), v] for c0, c1, (_, v)
                                   in zip(*b["seed_curves"], b["curve"], strict=True)]
    for key in ("task", "budget", "budget_evals", "metric", "best_peer", "cnt_evals_to_best_peer",
                "cnt_evals_ratio_to_best_peer", "machine"):
        assert merged[key] == one[key], key
    assert [f["folder"] for f in merged["merged_from"]] == [str(runs[k]) for k in ("s1cnt", "s0", "s1rf")]
    assert merged["command"].startswith("cntrain compare-merge ")
    assert merged["points"] == 2 and merged["n_val"] == 50
    assert "over 2 seeds" in (out / "table.md").read_text()
    for png in ("curves_evals.png", "curves_wall.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"


def test_a_row_of_one_folder_is_kept_and_a_merge_can_be_merged_again(runs: dict[str, Path],
                                                                     tmp_path: Path) -> None:
    first = tmp_path / "first"
    assert cli(["compare-merge", str(runs["s0"]), "--note", "seed 0 alone", "--out", str(first)]) == 0
    assert _read(first)["notes"] == ["seed 0 alone"]
    for m in ("cnt", "reinforce"):
        assert _read(first)["rows"][m] == _read(runs["s0"])["rows"][m]  # unchanged, seeds included
    again = tmp_path / "again"
    assert cli(["compare-merge", str(first), str(runs["s1cnt"]), str(runs["s1rf"]), "--out", str(again)]) == 0
    assert _read(again)["rows"]["cnt"]["per_seed"] == _read(runs["both"])["rows"]["cnt"]["per_seed"]
    assert _read(again)["notes"] == ["seed 0 alone"]  # a folder's notes are kept


def _error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    try:
        code = cli(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("cntrain: error: ") and err.count("\n") == 1, err
    return err


def test_a_seed_twice_is_refused(runs: dict[str, Path], tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    twin = tmp_path / "twin"
    shutil.copytree(runs["s0"], twin)
    err = _error(["compare-merge", str(runs["s0"]), str(twin), "--out", str(tmp_path / "o")], capsys)
    assert "repeat a seed" in err and "'cnt'" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("key, value", [("machine", {"cpu": "elsewhere"}), ("task", "fk"),
                                        ("budget_evals", 999)])
def test_another_machine_task_or_budget_is_refused(runs: dict[str, Path], tmp_path: Path, key: str,
                                                   value: Any, capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other"
    shutil.copytree(runs["s1cnt"], other)
    res = _read(other)
    res[key] = value
    (other / "results.json").write_text(json.dumps(res))
    err = _error(["compare-merge", str(runs["s0"]), str(other), "--out", str(tmp_path / "o")], capsys)
    assert f"another {key}" in err and str(other) in err


def test_seeds_are_read_from_the_command_of_an_older_folder(runs: dict[str, Path], tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """Folders written before rows kept their seeds: the seeds come from the folder's command."""
    old = tmp_path / "old"
    shutil.copytree(runs["s1cnt"], old)
    res = _read(old)
    assert "--seed 1 --seeds 1" in res["command"]
    for key in ("points", "n_val"):
        del res[key]
    del res["rows"]["cnt"]["seeds"]
    (old / "results.json").write_text(json.dumps(res))
    out = tmp_path / "o"
    assert cli(["compare-merge", str(runs["s0"]), str(old), "--out", str(out)]) == 0
    assert _read(out)["rows"]["cnt"]["seeds"] == [0, 1]
    assert capsys.readouterr().err == ""  # parsing the command prints nothing


def test_other_validation_or_measurement_points_are_refused(runs: dict[str, Path], tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    dense = _run(tmp_path / "dense", "--methods", "cnt", "--seed", "1", "--seeds", "1", "--points", "4")
    err = _error(["compare-merge", str(runs["s0"]), str(dense), "--out", str(tmp_path / "o")], capsys)
    assert "--points 2" in err and "with 4" in err and "validated alike" in err
    res = _read(dense)  # a folder that does not say its points, measured at other evaluation counts
    for key in ("points", "n_val"):
        del res[key]
    res["command"] = "written by hand"
    del res["rows"]["cnt"]["seeds"]
    (dense / "results.json").write_text(json.dumps(res))
    err = _error(["compare-merge", str(runs["s0"]), str(dense), "--out", str(tmp_path / "o")], capsys)
    assert "does not say its seeds" in err
    res["rows"]["cnt"]["seeds"] = [1]
    res["rows"]["cnt"]["seed_curves"][0].pop(1)
    (dense / "results.json").write_text(json.dumps(res))
    err = _error(["compare-merge", str(runs["s0"]), str(dense), "--out", str(tmp_path / "o")], capsys)
    assert "other evaluation counts" in err


def test_other_settings_need_a_rename(runs: dict[str, Path], tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    slow = _run(tmp_path / "slow", "--methods", "cnt", "--seed", "1", "--seeds", "1",
                "--set", "cnt.lr_factor=0.3")
    err = _error(["compare-merge", str(runs["s0"]), str(slow), "--out", str(tmp_path / "o")], capsys)
    assert "other settings" in err and f"--rename {slow}:cnt=" in err
    out = tmp_path / "renamed"
    assert cli(["compare-merge", str(runs["s0"]), str(slow), "--rename", f"{slow}:cnt=cnt lr x0.3",
                "--out", str(out)]) == 0
    rows = _read(out)["rows"]
    assert list(rows) == ["cnt", "reinforce", "cnt lr x0.3"]
    assert rows["cnt lr x0.3"]["settings"]["lr_factor"] == 0.3 and rows["cnt lr x0.3"]["seeds"] == [1]


def test_a_hand_merged_row_is_kept_alone_but_not_joined(runs: dict[str, Path], tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    legacy = tmp_path / "legacy"
    shutil.copytree(runs["s0"], legacy)
    res = _read(legacy)
    res["command"] = "cntrain compare arm --seed 0 ; cntrain compare arm --seed 1"
    for row in res["rows"].values():
        del row["seeds"]
    (legacy / "results.json").write_text(json.dumps(res))
    err = _error(["compare-merge", str(legacy), str(runs["s1cnt"]), "--out", str(tmp_path / "o")], capsys)
    assert "does not say its seeds" in err
    out = tmp_path / "alone"
    assert cli(["compare-merge", str(legacy), "--out", str(out)]) == 0
    assert _read(out)["rows"]["cnt"] == res["rows"]["cnt"]


@pytest.mark.parametrize("argv, message", [
    (["--out", "{tmp}/o", "{tmp}/none"], "results.json does not exist"),
    (["--out", "{s0}", "{s0}"], "holds the input folder"),
    (["{s0}", "{s0}", "--out", "{tmp}/o"], "a folder is named twice"),
    (["{s0}", "--rename", "cnt=x", "--out", "{tmp}/o"], "is not DIR:ROW=NAME"),
    (["{s0}", "--rename", "{s0}:pgpe=x", "--out", "{tmp}/o"], "has no row 'pgpe'"),
    (["{s0}", "--out", "{s1cnt}"], "already exists"),
    (["{s0}", "--out", "{s0}/.."], "holds the input folder"),
    (["{s0}", "{s0}/", "--out", "{tmp}/o"], "a folder is named twice"),
])
def test_bad_arguments_exit_2_with_one_line(runs: dict[str, Path], tmp_path: Path, argv: list[str],
                                            message: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a.format(tmp=tmp_path, s0=runs["s0"], s1cnt=runs["s1cnt"]) for a in argv]
    assert message in _error(["compare-merge", *argv], capsys)


@pytest.mark.parametrize("text, message", [
    ("{not json", "is not JSON"),
    ("3", "not a JSON object"),
    ('{"task": "arm"}', "no budget_evals, metric, higher_is_better, machine, rows"),
])
def test_a_file_that_is_not_a_result_is_named(tmp_path: Path, text: str, message: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "results.json").write_text(text)
    err = _error(["compare-merge", str(tmp_path / "bad"), "--out", str(tmp_path / "o")], capsys)
    assert message in err


@pytest.mark.parametrize("change, message", [
    (lambda r: r.update(rows=[]), "rows must be a non-empty object"),
    (lambda r: r["rows"].update(cnt=3), "row 'cnt' is not a row"),
    (lambda r: r["rows"]["cnt"].pop("per_seed"), "row 'cnt' is not a row"),
    (lambda r: r["rows"]["cnt"].update(seeds=[0, 1]), "not one integer per seed"),
    (lambda r: r["rows"]["cnt"].update(seed_wall_s=[1.0, 2.0]), "has 2 seed_wall_s for 1 seeds"),
    (lambda r: r.update(jobs=None), "jobs must be an integer"),
])
def test_a_malformed_row_is_named(runs: dict[str, Path], tmp_path: Path, change: Any, message: str,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(runs["s0"], bad)
    res = _read(bad)
    change(res)
    (bad / "results.json").write_text(json.dumps(res))
    assert message in _error(["compare-merge", str(bad), "--out", str(tmp_path / "o")], capsys)


def test_overwrite_replaces_only_a_folder_cntrain_wrote(runs: dict[str, Path], tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    assert cli(["compare-merge", str(runs["s0"]), "--out", str(out)]) == 0
    assert cli(["compare-merge", str(runs["s1cnt"]), "--out", str(out), "--overwrite"]) == 0
    assert _read(out)["rows"]["cnt"]["seeds"] == [1]
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("a user's file")
    err = _error(["compare-merge", str(runs["s0"]), "--out", str(mine), "--overwrite"], capsys)
    assert "not written by cntrain" in err and (mine / "notes.txt").read_text() == "a user's file"


def _score_folder(seed: int, cnt: float, snes: float) -> dict[str, Any]:
    """A pendulum-like results.json of one seed (returns: higher is better), built as compare builds it."""
    def row(final: float) -> dict[str, Any]:
        curve = [[0, 900.0], [100, final]]
        return {"final": {"mean": final, "std": 0.0}, "per_seed": [final], "best_val": final, "evals": 100,
                "wall_s": 2.0, "curve": curve, "curve_wall": [[0.0, 900.0], [2.0, final]],
                "band": [[e, v, v] for e, v in curve], "seed_wall_s": [2.0],
                "seed_curves": [[[0, 0.0, 900.0], [100, 2.0, final]]], "settings": {}, "info": {},
                "seeds": [seed]}

    rows = {"cnt": row(cnt), "snes": row(snes), "pgpe": row(300.0)}
    return results("pendulum", "quick", 100, "return", rows, ("snes", "pgpe"),
                   higher_is_better=True, machine={"cpu": "x"},
                   command=f"cntrain compare pendulum --seed {seed}")


def test_a_row_without_a_curve_merges_again_from_its_file(tmp_path: Path) -> None:
    """An SB3 row has no validation curve; its best validation, NaN, is written as null."""
    res = _score_folder(0, 150.0, 140.0)
    res["rows"]["sac"] = {**res["rows"]["snes"], "curve": [], "curve_wall": [], "band": [],
                          "seed_curves": [[]], "best_val": math.nan}
    (tmp_path / "a").mkdir()
    write_json(tmp_path / "a" / "results.json", res)
    assert cli(["compare-merge", str(tmp_path / "a"), "--out", str(tmp_path / "m1")]) == 0
    assert cli(["compare-merge", str(tmp_path / "m1"), "--out", str(tmp_path / "m2")]) == 0
    sac = _read(tmp_path / "m2")["rows"]["sac"]
    assert sac["best_val"] is None and sac["curve"] == [] and sac["per_seed"] == [-140.0]
    assert _read(tmp_path / "m2")["best_peer"] == "snes"


def test_a_diverged_seed_gives_nan_not_a_traceback() -> None:
    a, b = _score_folder(0, 150.0, 140.0), _score_folder(1, 170.0, 160.0)
    a["rows"]["snes"]["per_seed"] = [None]  # a test error that was not finite, as results.json holds it
    res = merge([("a", a), ("b", b)], {}, "merge")
    snes = res["rows"]["snes"]
    assert math.isnan(snes["final"]["mean"]) and math.isnan(snes["final"]["std"])


def test_scores_are_merged_as_scores() -> None:
    res = merge([("a", _score_folder(0, 150.0, 140.0)), ("b", _score_folder(1, 170.0, 160.0))], {}, "merge")
    cnt, snes = res["rows"]["cnt"], res["rows"]["snes"]
    assert res["higher_is_better"] is True and res["best_peer"] == "snes"
    assert cnt["per_seed"] == [-150.0, -170.0] and cnt["final"]["mean"] == -160.0  # returns, not errors
    assert snes["best_val"] == -150.0 and cnt["curve"] == [[0, -900.0], [100, -160.0]]
    assert cnt["band"][-1] == [100, -170.0, -150.0] and cnt["final"]["std"] == pytest.approx(14.142, abs=1e-3)
    assert res["rows"]["pgpe"]["final"]["mean"] == -300.0  # the worst return, not the best peer
    assert res["cnt_evals_to_best_peer"] is None  # CNT's mean validation (-160) never reaches -150
