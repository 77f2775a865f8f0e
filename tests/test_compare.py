"""``cntrain compare``: argument errors, the results layout, the derived figures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cntrain.compare import main
from cntrain.compare_report import evals_to_reach, results


@pytest.mark.parametrize("argv, message", [
    (["nosuchtask"], "unknown task"),
    (["arm", "--methods", "cnt,nosuch"], "--methods"),
    (["arm", "--methods", "cnt", "cnt"], "--methods"),
    (["arm", "--seeds", "0"], "--seeds must be >= 1"),
    (["arm", "--budget", "huge"], "--budget must be quick or paper"),
    (["arm", "--seeds", "two"], "invalid int value"),
])
def test_bad_arguments_exit_2_with_one_line(argv: list[str], message: str, capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cntrain: error: ") and message in err, err
    assert not (tmp_path / "out").exists()


def test_existing_folder_without_overwrite_is_refused(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "mine.txt").write_text("keep")
    assert main(["arm", "--methods", "cnt", "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert capsys.readouterr().err.startswith("cntrain: error: ")
    assert (tmp_path / "out" / "mine.txt").read_text() == "keep"


def test_results_layout_on_a_tiny_budget(tmp_path: Path) -> None:
    pytest.importorskip("evotorch")
    out = tmp_path / "cmp"
    budget = 3 * 256 * 20  # 20 CNT steps
    code = main(["arm", "--methods", "cnt,pgpe,reinforce,oracle", "--seeds", "2",
                 "--budget-evals", str(budget),
                 "--points", "4", "--n-val", "200", "--out", str(out), "--quiet"])
    assert code == 0
    res = json.loads((out / "results.json").read_text())
    keys = {"task", "budget", "metric", "higher_is_better", "rows", "best_peer", "cnt_evals_to_best_peer"}
    assert keys <= set(res)
    assert res["task"] == "arm" and res["budget"] == "custom" and res["higher_is_better"] is False
    assert list(res["rows"]) == ["cnt", "pgpe", "reinforce", "oracle"]
    for name, row in res["rows"].items():
        assert {"final", "evals", "wall_s", "curve"} <= set(row)
        assert set(row["final"]) >= {"mean", "std"} and len(row["per_seed"]) == 2
        assert 0 < row["evals"] <= budget, name
        assert row["curve"][0][0] == 0 and all(len(p) == 2 for p in row["curve"])
        evals = [p[0] for p in row["curve"]]
        assert evals == sorted(evals) and evals[-1] == row["evals"]
    assert res["rows"]["cnt"]["evals"] == budget  # 20 steps x 3 networks x 256
    assert res["rows"]["pgpe"]["evals"] == (budget // (64 * 32)) * 64 * 32
    assert res["best_peer"] in ("pgpe", "reinforce")
    assert (out / "table.md").read_text().count("\n| ") == 5  # header + 4 methods
    for png in ("curves_evals.png", "curves_wall.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"


def test_evals_to_reach_and_best_peer() -> None:
    assert evals_to_reach([[0, 2.0], [10, 1.0], [20, 0.5]], 0.9) == 20
    assert evals_to_reach([[0, 2.0], [10, 1.0]], 0.5) is None

    def row(final: float, best_val: float, curve: list[list[float]]) -> dict[str, object]:
        return {"final": {"mean": final, "std": 0.0}, "best_val": best_val, "evals": 100, "curve": curve}

    rows = {"cnt": row(0.1, 0.1, [[0, 1.0], [5, 0.3], [100, 0.1]]),
            "snes": row(0.3, 0.31, [[0, 1.0], [100, 0.31]]),
            "pgpe": row(0.5, 0.5, [[0, 1.0], [100, 0.5]]), "oracle": row(0.01, 0.01, [[0, 1.0], [100, 0.01]])}
    res = results("arm", "quick", 100, "error", rows, ("pgpe", "snes"))
    assert res["best_peer"] == "snes"  # the oracle is no peer
    assert res["cnt_evals_to_best_peer"] == 5 and res["cnt_evals_ratio_to_best_peer"] == 0.05


def test_a_missing_extra_names_cntrain_peers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from cntrain._extras import MissingExtraError

    monkeypatch.setitem(sys.modules, "evotorch", None)  # as if not installed
    with pytest.raises(MissingExtraError, match=r"cntrain\[peers\]"):
        main(["arm", "--methods", "cnt,snes", "--out", str(tmp_path / "out"), "--quiet"])
    assert not (tmp_path / "out").exists()
