import dataclasses
import json
import typing
from pathlib import Path

import pytest

from cntrain.experiments import drum as exp

RHYTHM = "# a short performance\n300\n700\n1100\n1500\n1900\n2300\n"


def _tiny(tmp_path: Path, **kw: object) -> exp.DrumExperimentConfig:
    f = tmp_path / "perf.txt"
    f.write_text(RHYTHM)
    base = dict(out=tmp_path / "run", hidden=(8,), max_steps=12, eval_every=4, n_train_rhythms=4,
                n_val=1, n_test=1, test_duration_ms=2000, replay_rounds=1, rhythm_file=f, quiet=True,
                batch_size=32)
    return exp.config_for("quick", **{**base, **kw})


@pytest.fixture(autouse=True)
def _few_replay_rhythms(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(exp, "REPLAY_RHYTHMS", 2)  # 64 in a real run


def test_writes_results_layout(tmp_path: Path) -> None:
    results = exp.run(_tiny(tmp_path))
    out = tmp_path / "run"
    for name in ("results.json", "table.md", "performance.png", "curves.png", "config.json"):
        assert (out / name).is_file(), name
    doc = json.loads((out / "results.json").read_text())
    assert doc["experiment"] == "drum" and doc["budget"] == "quick" and doc["steps"] == 12
    assert set(doc["rows"]) == {"theta1", "theta2", "theta3", "scripted", "phi"}
    for key in ("theta1", "theta2", "theta3", "scripted"):  # sim: the mean over 1 random + 1 metric rhythm
        row = doc["rows"][key]
        assert row["sim"] == pytest.approx((row["sim_random"] + row["sim_metric"]) / 2), key
    scripted = doc["rows"]["scripted"]  # the model-based controller, on its own model
    assert scripted["sim"] > 0.99 and 0 < scripted["sim_ms_error"] < 5.0  # its strokes aim at bin centres
    assert scripted["real_onsets_played"] == 6  # one stroke per onset of the rhythm file
    assert "impossible" in doc["rows"]["phi"]["note"]
    assert doc["performance"]["onsets"] == 6 and doc["paper"]["cnt"] == {"sim": 1.0, "real": 0.86}
    assert doc["task"]["bin_ms"] == 10 and doc["task"]["plant"]["tau_s"] == 0.02
    # validations at steps 4 and 6 (end of stage 1 of 2), 8 and 12; 12 steps of 32 windows
    assert doc["curves"]["theta1"][0] == [128, 192, 256, 384]
    table = (out / "table.md").read_text()
    assert "0.86" in table and "theta_3" in table and "impossible" in table
    assert "inference network (paper: one at random)" in table
    assert results["rows"]["theta1"]["sim"] == doc["rows"]["theta1"]["sim"]
    assert (out / "checkpoints" / "cnt.pt").is_file()


def test_corners_and_penalties_train_and_are_reported(tmp_path: Path) -> None:
    cfg = _tiny(tmp_path, corners=True, rebound_penalty=0.25, height_penalty=0.5, aim_ms=-1.0,
                explore_sigma=2.0, max_steps=4, eval_every=4, replay_rounds=0)
    exp.run(cfg)
    table = (tmp_path / "run" / "table.md").read_text()
    assert "slow (tau x1.2, restitution and limit x0.8, delay 2 ms)" in table
    assert "rebound penalty 0.25" in table and "height penalty 0.5 above 0.2 rad" in table
    assert "critic aims -1 ms" in table and "exploration noise 2 rad/s" in table
    assert json.loads((tmp_path / "run" / "config.json").read_text())["corners"] is True


@pytest.mark.parametrize("text, msg", [("100\n50\n", "line 2"), ("-1\n", "line 1: onset time -1"),
                                       ("x y\n", "line 1: cannot read 'x'")])
def test_bad_rhythm_file_fails_before_any_work(tmp_path: Path, text: str, msg: str) -> None:
    cfg = _tiny(tmp_path)
    assert cfg.rhythm_file is not None
    cfg.rhythm_file.write_text(text)
    with pytest.raises(ValueError, match=msg):
        exp.run(cfg)
    assert not (tmp_path / "run").exists()


def test_empty_performance_is_refused_before_training(tmp_path: Path) -> None:
    """An empty rhythm file used to report every "real" cosine as 0.000 after training; now refused."""
    cfg = _tiny(tmp_path, replay_rounds=0, max_steps=2, eval_every=2)
    assert cfg.rhythm_file is not None
    cfg.rhythm_file.write_text("# no onsets at all\n")
    with pytest.raises(ValueError, match="--rhythm-file .* holds no onset times"):
        exp.run(cfg)
    assert not (tmp_path / "run" / "results.json").exists()


@pytest.mark.parametrize("bad, flag", [
    ({"n_networks": 1}, "--n-networks"), ({"lr": 0.0}, "--lr"),
    ({"test_duration_ms": 1100}, "--test-duration"),
    ({"replay_rounds": -1}, "--replay-rounds"), ({"headroom": 0.9}, "--headroom"),
    ({"rebound_penalty": -1.0}, "--rebound-penalty"), ({"height_penalty": -0.5}, "--height-penalty"),
    ({"explore_sigma": -1.0}, "--explore-sigma"), ({"aim_ms": -5.0}, "--aim-ms"), ({"n_val": 0}, "--n-val"),
    ({"n_test": 0}, "--n-test"), ({"selection": "worst"}, "--selection"),
])
def test_bad_config_fails_before_any_work(tmp_path: Path, bad: dict, flag: str) -> None:
    with pytest.raises(ValueError, match=flag):
        exp.run(_tiny(tmp_path, **bad))
    assert not (tmp_path / "run").exists()


def test_unknown_budget() -> None:
    with pytest.raises(ValueError, match="unknown budget"):
        exp.config_for("huge")


def test_recipe_presets_set_the_readme_recipe_and_later_flags_win() -> None:
    quick = exp.config_for("quick", recipe="recommended")
    assert quick.recipe == "recommended"
    assert (quick.headroom, quick.rebound_penalty, quick.height_penalty, quick.corners,
            quick.explore_sigma, quick.aim_ms) == (1.5, 0.5, 0.5, True, 2.0, -1.0)
    assert quick.selection == "best"
    assert (quick.batch_size, quick.eval_every, quick.max_steps, quick.replay_rounds) == (128, 250, 2500, 4)
    assert quick.n_val == 32
    paper = exp.config_for("paper", recipe="recommended")  # the 24-seed recipe of the README
    assert (paper.batch_size, paper.eval_every, paper.max_steps, paper.replay_rounds) == (128, 250, 10000, 19)
    assert (paper.corners, paper.aim_ms, paper.n_val) == (True, -1.5, 16)
    assert exp.config_for("quick", recipe="recommended", aim_ms=0.0, max_steps=7).aim_ms == 0.0
    plain = exp.config_for("quick")  # the paper recipe: every beyond-paper option off
    assert plain == exp.config_for("quick", recipe="paper") and plain.recipe == "paper"
    assert (plain.headroom, plain.rebound_penalty, plain.height_penalty, plain.corners, plain.explore_sigma,
            plain.aim_ms, plain.max_steps) == (1.0, 0.0, 0.0, False, 0.0, 0.0, 5000)
    assert plain.selection == "random"
    assert exp.config_for("paper") == exp.DrumExperimentConfig()  # the paper budget is the defaults


def test_the_config_stays_lean() -> None:
    """Issue 27: at most 30 options (every field a flag; no nested config)."""
    hints = typing.get_type_hints(exp.DrumExperimentConfig)  # field types, not their source strings
    assert len(dataclasses.fields(exp.DrumExperimentConfig)) == len(hints) <= 30
    assert not any(dataclasses.is_dataclass(t) for t in hints.values())


def test_unknown_recipe_fails_naming_the_flag(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"unknown recipe 'best'.*--recipe"):
        exp.config_for("quick", recipe="best")
    with pytest.raises(ValueError, match="--recipe must be paper|recommended"):
        exp.run(dataclasses.replace(_tiny(tmp_path), recipe="best"))  # type: ignore[arg-type]
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_quick_budget_goal(tmp_path: Path) -> None:
    """The issue's quick-budget goal on the real preset (about 2.5 min on 2 busy cores), seed 0:
    sim cosine >= 0.8 (measured 0.846 / 0.845 / 0.875, README); other seeds reach 0.78-0.93."""
    results = exp.run(exp.config_for("quick", out=tmp_path / "run", quiet=True))
    for i in (1, 2, 3):
        row = results["rows"][f"theta{i}"]
        assert row["sim"] >= 0.8, (i, row)


@pytest.mark.slow
def test_recommended_quick_recipe_meets_both_goals_on_seed_0(tmp_path: Path) -> None:
    """``--budget quick --recipe recommended`` (about 3 min), seed 0: the chosen network meets the
    issue's full goals, sim >= 0.99 and real >= 0.90 (measured 0.9941 / 0.9641, README), and every
    network the quick goal (sim >= 0.8)."""
    results = exp.run(exp.config_for("quick", "recommended", out=tmp_path / "run", quiet=True))
    chosen = results["rows"][results["chosen"]]
    assert chosen["sim"] >= 0.99 and chosen["real"] >= 0.90, chosen
    assert min(results["rows"][f"theta{i}"]["sim"] for i in (1, 2, 3)) >= 0.8
