"""``cntrain compare``: argument errors, the results layout, the derived figures."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
import torch

import cntrain.tasks.base
from cntrain import CollaborativeTrainer
from cntrain.baselines.es import ESSettings
from cntrain.compare import main, parse
from cntrain.compare_methods import (
    DEFAULTS,
    EXTENDED,
    GRIDS,
    CNTSettings,
    check_method_settings,
    cnt_recipe,
    run_method,
    settings_record,
)
from cntrain.compare_report import evals_to_reach, results
from cntrain.compare_tasks import TASKS, build


@pytest.mark.parametrize("argv, message", [
    (["nosuchtask"], "unknown task"),
    (["arm", "--methods", "cnt,nosuch"], "--methods"),
    (["arm", "--methods", "cnt", "cnt"], "--methods"),
    (["arm", "--seeds", "0"], "--seeds must be >= 1"),
    (["arm", "--budget", "huge"], "--budget must be quick or paper"),
    (["arm", "--seeds", "two"], "invalid int value"),
    (["arm", "--methods", "cnt,td3"], "need an environment"),
    (["arm", "--methods", "snes", "--set", "snes"], "is not METHOD.FIELD=VALUE"),
    (["arm", "--methods", "cnt", "--set", "snes.batch=4"], "'snes' is not among --methods"),
    (["arm", "--methods", "snes", "--set", "snes.sigma=4"], "snes has fields popsize, batch"),
    (["arm", "--methods", "oracle", "--set", "oracle.lr=1"], "oracle has no settings"),
    (["arm", "--methods", "snes", "--set", "snes.batch=2.5"], "batch takes an integer"),
    (["arm", "--methods", "snes", "--set", "snes.stdev_init=x"], "stdev_init takes a number"),
    (["arm", "--methods", "snes", "--set", "snes.batch=0"], "batch must be a finite number > 0"),
    (["arm", "--methods", "snes", "--set", "snes.stdev_init=nan"], "must be a finite number > 0"),
    (["arm", "--methods", "snes", "--set", "snes.batch=4", "--tune"], "--set and --tune"),
    (["arm", "--methods", "pgpe", "--set", "pgpe.popsize=63"], "popsize must be >= 2 and even"),
    (["arm", "--methods", "cem", "--set", "cem.popsize=4"], "popsize must be >= 8 (its parents"),
    (["arm", "--methods", "cem", "--set", "cem.center_lr=0.1"], "cem has fields popsize, batch, stdev_init"),
    (["arm", "--methods", "pgpe", "--set", "pgpe.center_lr=fast"], "center_lr takes a number or none"),
    (["arm", "--methods", "cnt", "--set", "cnt.explore_sigma=-1"], "explore_sigma must be a finite number >"),
    (["arm", "--methods", "snes", "--set", "snes.batch=8", "--set", "snes.batch=16"], "snes.batch is given"),
    (["arm", "--methods", "snes", "--set", "snes.batch=100000"], "scores 6,400,000 outputs, more than"),
    (["arm", "--methods", "cnt", "--budget-evals", "1000", "--set", "cnt.batch_factor=2"],
     "one step of cnt scores 1,536 outputs"),
    (["arm", "--methods", "reinforce", "--set", "reinforce.batch=1"], "batch must be >= 2"),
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
        seeds = row["seed_curves"]  # per seed [evals, wall_s, error]; the mean curve is their mean
        assert len(seeds) == 2 and len(row["seed_wall_s"]) == 2
        assert row["wall_s"] == pytest.approx(sum(row["seed_wall_s"]) / 2)
        for i, (e, v) in enumerate(row["curve"]):
            assert e == pytest.approx((seeds[0][i][0] + seeds[1][i][0]) / 2)
            assert v == pytest.approx((seeds[0][i][2] + seeds[1][i][2]) / 2)
            pair = [seeds[0][i][2], seeds[1][i][2]]
            assert row["band"][i][1:] == [min(pair), max(pair)]
    assert res["rows"]["cnt"]["evals"] == budget  # 20 steps x 3 networks x 256
    assert res["rows"]["pgpe"]["evals"] == (budget // (64 * 32)) * 64 * 32
    assert res["best_peer"] in ("pgpe", "reinforce")
    assert (out / "table.md").read_text().count("\n| ") == 5  # header + 4 methods
    for png in ("curves_evals.png", "curves_wall.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"


def test_set_replaces_fields_of_the_saved_setting() -> None:
    args = parse(["pendulum", "--methods", "cnt,snes,pgpe", "--set", "snes.stdev_init=0.1",
                  "--set", "snes.batch=8", "--set", "cnt.lr_factor=3.333", "--set", "pgpe.center_lr=none"])
    assert args.overrides == {"snes": ESSettings(64, 8, 0.1), "cnt": CNTSettings(3.333, 1.0),
                              "pgpe": ESSettings(64, 4, 0.002, None)}  # pendulum's saved pgpe: step 0.02


def test_a_set_setting_is_what_the_row_runs(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    budget = 3 * 256 * 8
    assert main(["arm", "--methods", "cnt", "--set", "cnt.batch_factor=0.5", "--seeds", "1",
                 "--budget-evals", str(budget), "--points", "2", "--n-val", "100", "--out", str(out),
                 "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    row = res["rows"]["cnt"]
    assert row["settings"]["batch_size"] == 128 and row["settings"]["batch_factor"] == 0.5
    assert row["evals"] == budget and row["info"]["steps"] == 16  # 16 steps of 3 x 128
    assert res["tuning"].startswith("--set cnt.batch_factor=0.5; otherwise saved defaults")


def test_every_saved_default_is_a_setting_its_grid_tried() -> None:
    # the tuned defaults are copied by hand from --tune's results.json: a typo must not pass
    for task, chosen in DEFAULTS.items():
        assert task in TASKS
        for method, setting in chosen.items():
            tried = GRIDS[method] + EXTENDED.get(task, {}).get(method, [])
            assert setting in tried, (task, method, setting)


def test_extended_settings_lie_past_their_grid_and_are_valid() -> None:
    for task, methods in EXTENDED.items():
        assert task in TASKS
        for method, tried in methods.items():
            assert len(set(tried)) == len(tried) and not set(tried) & set(GRIDS[method]), (task, method)
            for setting in tried:
                assert setting is not None
                check_method_settings(method, setting)  # raises where the method could not run it


def test_cnt_grid_scales_the_recipe_and_keeps_the_budget() -> None:
    assert len(GRIDS["cnt"]) == len(set(GRIDS["cnt"])) == 4 <= len(GRIDS["pgpe"])  # no larger than a peer's
    ct = build("arm")  # recipe: lr 1e-3, batch 256
    small = CNTSettings(lr_factor=0.3, batch_factor=0.25)
    assert cnt_recipe(ct, small)["lr"] == pytest.approx(3e-4) and cnt_recipe(ct, small)["batch_size"] == 64
    assert cnt_recipe(ct, CNTSettings()) == {**ct.recipe, "lr": 1e-3, "lr_final": 0.0, "explore_sigma": 0.0}
    record = settings_record(ct, small)
    assert record["batch_size"] == 64 and record["lr_factor"] == 0.3 and record["lr"] == pytest.approx(3e-4)
    x_val = ct.validation_inputs(50, 0)
    budget = 3 * 256 * 8
    base, quarter = (run_method(ct, "cnt", budget, 0, x_val, s, points=2) for s in (CNTSettings(), small))
    assert base.info["steps"] == 8 and quarter.info["steps"] == 32  # the same evaluations in 4x the steps
    assert base.evals == quarter.evals == budget


def test_cnt_exploration_noise_reaches_the_trainer(monkeypatch: pytest.MonkeyPatch) -> None:
    ct = build("arm")
    assert cnt_recipe(ct, CNTSettings())["explore_sigma"] == 0.0  # off: the paper's trainer
    noisy = CNTSettings(explore_sigma=0.1)
    assert cnt_recipe(ct, noisy)["explore_sigma"] == 0.1
    assert settings_record(ct, noisy)["explore_sigma"] == 0.1
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="explore_sigma"):
            check_method_settings("cnt", CNTSettings(explore_sigma=bad))
    off = parse(["arm", "--methods", "cnt", "--set", "cnt.explore_sigma=0"]).overrides["cnt"]
    assert off.explore_sigma == 0
    seen: list[float] = []

    def spy(*args: Any, **kwargs: Any) -> CollaborativeTrainer:
        seen.append(kwargs["explore_sigma"])
        return CollaborativeTrainer(*args, **kwargs)

    monkeypatch.setattr(cntrain.tasks.base, "CollaborativeTrainer", spy)
    x_val = ct.validation_inputs(50, 0)
    plain, explored = (run_method(ct, "cnt", 3 * 256 * 4, 0, x_val, s, points=2)
                       for s in (CNTSettings(), noisy))
    assert seen == [0.0, 0.1]
    assert plain.evals == explored.evals == 3 * 256 * 4  # the noise costs no evaluations
    weights = [[p.detach().clone() for p in r.network.parameters()] for r in (plain, explored)]
    assert any(not torch.equal(a, b) for a, b in zip(*weights, strict=True))  # the noise changed the training


def test_the_pendulum_schedule_follows_cnts_learning_rate() -> None:
    pytest.importorskip("gymnasium")
    lr_of = build("pendulum").schedule(100, 10, 3e-4, 1.5e-5)  # type: ignore[misc]
    assert lr_of(0) == pytest.approx(3e-4) and 1.5e-5 < lr_of(9) < 3e-5  # down to lr_final at step 10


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


def test_scores_are_reported_as_scores_and_ranked_by_them() -> None:
    def row(final: float, best_val: float, curve: list[list[float]]) -> dict[str, object]:
        return {"final": {"mean": final, "std": 2.0}, "per_seed": [final], "best_val": best_val,
                "evals": 100, "curve": curve, "curve_wall": [[0.0, v] for _, v in curve],
                "band": [[e, v, v + 1] for e, v in curve], "seed_curves": [[[e, 1.0, v] for e, v in curve]]}

    # errors are minus returns: snes (-150) beats pgpe (-300); CNT reaches 150 at 40 evaluations
    rows = {"cnt": row(140.0, 140.0, [[0, 900.0], [40, 150.0], [100, 140.0]]),
            "snes": row(150.0, 150.0, [[0, 900.0], [100, 150.0]]),
            "pgpe": row(300.0, 300.0, [[0, 900.0], [100, 300.0]])}
    res = results("pendulum", "quick", 100, "return", rows, ("pgpe", "snes"), higher_is_better=True)
    assert res["higher_is_better"] is True and res["best_peer"] == "snes"
    assert res["cnt_evals_to_best_peer"] == 40
    cnt = res["rows"]["cnt"]
    assert cnt["final"] == {"mean": -140.0, "std": 2.0} and cnt["per_seed"] == [-140.0]
    assert cnt["curve"][-1] == [100, -140.0] and cnt["best_val"] == -140.0
    assert cnt["band"][0] == [0, -901.0, -900.0]  # min <= max after the flip
    assert cnt["seed_curves"] == [[[0, 1.0, -900.0], [40, 1.0, -150.0], [100, 1.0, -140.0]]]
    assert rows["cnt"]["final"]["mean"] == 140.0  # the input rows are not changed


def test_pendulum_compare_reports_returns_and_the_combination(tmp_path: Path) -> None:
    pytest.importorskip("evotorch")
    out = tmp_path / "pend"
    budget = 3 * 256 * 16
    code = main(["pendulum", "--methods", "cnt,snes,cnt_snes", "--seeds", "1", "--budget-evals", str(budget),
                 "--points", "4", "--n-val", "40", "--out", str(out), "--quiet"])
    assert code == 0
    res = json.loads((out / "results.json").read_text())
    assert res["higher_is_better"] is True
    for name, row in res["rows"].items():
        assert -2000 < row["final"]["mean"] < 0, name  # a 200-step episode return
        assert all(v < 0 for _, v in row["curve"]), name
    combo = res["rows"]["cnt_snes"]
    evals = [p[0] for p in combo["curve"]]
    assert evals == sorted(evals) and 0 < combo["evals"] <= budget
    assert combo["info"]["cnt_evals"] == budget // 2  # CNT's half: 8 steps of 3 x 256
    half = [p for p in combo["curve"] if p[0] <= budget // 2]  # CNT's points, then the ES half's start
    assert half[-1][0] == half[-2][0] == budget // 2
    assert half[-1][1] == pytest.approx(max(v for _, v in half[:-1]), rel=1e-6)  # SNES starts at CNT's best
    assert "higher is better" in (out / "table.md").read_text()


@pytest.mark.slow
def test_drum_compare_runs_end_to_end(tmp_path: Path) -> None:
    pytest.importorskip("evotorch")
    out = tmp_path / "drum"
    assert main(["drum", "--methods", "cnt,snes,oracle", "--seeds", "1", "--budget-evals", str(3 * 128 * 4),
                 "--points", "2", "--n-val", "64", "--out", str(out), "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert list(res["rows"]) == ["cnt", "snes"]  # the drum's critic is not differentiable: no oracle
    assert res["higher_is_better"] is True
    assert all(0 <= r["final"]["mean"] <= 1 for r in res["rows"].values())  # a cosine similarity
    # validated by the strict cosine of closed-loop play (a cosine too), not the dense critic's mean
    assert all(0 <= v <= 1 for r in res["rows"].values() for _, v in r["curve"])


def test_sb3_rows_count_environment_steps_and_have_no_curve(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np

    from cntrain.baselines import sb3

    pytest.importorskip("gymnasium")
    trained: list[int] = []

    def fake_train(algo: str, seed: int = 0, **kw: object) -> tuple[object, float]:
        trained.append(seed)
        return object(), 1.5

    def zero_torque(model: object) -> object:  # a stand-in agent: always 0 N m
        return lambda obs, t: np.zeros((len(obs), 1))

    monkeypatch.setattr(sb3, "train_sb3", fake_train)
    monkeypatch.setattr(sb3, "sb3_planner", zero_torque)
    out = tmp_path / "sb3"
    assert main(["pendulum", "--methods", "td3", "--seeds", "2", "--points", "2", "--n-val", "10",
                 "--out", str(out), "--quiet"]) == 0
    assert trained == [0, 1]
    row = json.loads((out / "results.json").read_text())["rows"]["td3"]
    assert row["evals"] == sb3.ZOO["td3"]["n_timesteps"] and row["info"]["env_steps"] == row["evals"]
    assert row["curve"] == [] and row["wall_s"] == 1.5
    assert -2000 < row["final"]["mean"] < -500  # hanging down with no torque: a poor return
    assert "env steps" in (out / "table.md").read_text()


def test_jobs_run_the_same_runs_in_worker_processes(tmp_path: Path) -> None:
    common = ["arm", "--methods", "cnt,reinforce", "--tune", "--seeds", "2", "--budget-evals", str(64 * 32),
              "--points", "1", "--n-val", "50", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "one")]) == 0
    assert main([*common, "--jobs", "2", "--out", str(tmp_path / "two")]) == 0
    one, two = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("one", "two"))
    assert two["jobs"] == 2 and one["jobs"] == 1
    assert [t["val_error"] for t in one["tuning"]["reinforce"]["tried"]] == \
        [t["val_error"] for t in two["tuning"]["reinforce"]["tried"]]  # 4 settings, the same errors
    assert one["tuning"]["reinforce"]["chosen"] == two["tuning"]["reinforce"]["chosen"]
    for m in ("cnt", "reinforce"):
        assert one["rows"][m]["per_seed"] == two["rows"][m]["per_seed"]
        assert [p[1] for p in one["rows"][m]["curve"]] == [p[1] for p in two["rows"][m]["curve"]]
