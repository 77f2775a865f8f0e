import dataclasses
import json
from pathlib import Path

import pytest
import torch

from cntrain.experiments import drum as exp

RHYTHM = "# a short performance\n300\n700\n1100\n1500\n1900\n2300\n"


def _tiny(tmp_path: Path, **kw: object) -> exp.DrumExperimentConfig:
    f = tmp_path / "perf.txt"
    f.write_text(RHYTHM)
    base = dict(out=tmp_path / "run", hidden=(8,), max_steps=12, eval_every=4, n_train_rhythms=4,
                n_val_rhythms=1, n_test_random=1, n_test_metric=1, test_duration_ms=2000, replay_rounds=1,
                n_replay_rhythms=1, rhythm_file=f, plot_from_s=0.0, quiet=True, batch_size=32)
    return exp.config_for("quick", **{**base, **kw})


def test_writes_results_layout(tmp_path: Path) -> None:
    results = exp.run(_tiny(tmp_path))
    out = tmp_path / "run"
    for name in ("results.json", "table.md", "performance.png", "curves.png", "config.json"):
        assert (out / name).is_file(), name
    doc = json.loads((out / "results.json").read_text())
    assert doc["experiment"] == "drum" and doc["budget"] == "quick" and doc["steps"] == 12
    assert {"theta1", "theta2", "theta3", "scripted", "phi"} <= set(doc["rows"])
    for key in ("theta1", "theta2", "theta3", "scripted"):
        row = doc["rows"][key]
        assert 0.0 <= row["sim"] <= 1.0 and 0.0 <= row["real"] <= 1.0
        assert row["sim_ms_error"] is None or row["sim_ms_error"] >= 0  # NaN (nothing matched) -> null
    assert doc["rows"]["scripted"]["sim"] > 0.99  # the model-based controller, on its own model
    assert "impossible" in doc["rows"]["phi"]["note"]
    assert doc["performance"]["onsets"] == 6 and doc["paper"]["cnt"] == {"sim": 1.0, "real": 0.86}
    table = (out / "table.md").read_text()
    assert "0.86" in table and "theta_3" in table and "impossible" in table
    assert results["rows"]["theta1"]["sim"] == doc["rows"]["theta1"]["sim"]
    assert (out / "checkpoints" / "cnt.pt").is_file()


def test_plant_spread_trains_and_is_reported(tmp_path: Path) -> None:
    cfg = _tiny(tmp_path, plant_spread=0.2, plant_max_delay_ms=3, plant_groups=8, max_steps=4, eval_every=4,
                replay_rounds=0)
    exp.run(cfg)
    table = (tmp_path / "run" / "table.md").read_text()
    assert "training plants randomised" in table and "delay 0-3 ms, 8 per batch" in table
    assert json.loads((tmp_path / "run" / "config.json").read_text())["plant_spread"] == 0.2


def test_corners_train_and_are_reported(tmp_path: Path) -> None:
    cfg = _tiny(tmp_path, corners=True, corner_spread=0.1, corner_delay_ms=3, rebound_penalty=0.25,
                height_penalty=0.5, max_steps=4, eval_every=4, replay_rounds=0)
    exp.run(cfg)
    table = (tmp_path / "run" / "table.md").read_text()
    assert "slow (tau x1.1, restitution and limit x0.9, delay 3 ms)" in table
    assert "rebound penalty 0.25" in table and "height penalty 0.5 above 0.2 rad" in table
    assert json.loads((tmp_path / "run" / "config.json").read_text())["corners"] is True


def test_init_from_fine_tunes_the_kept_networks_of_an_earlier_run(tmp_path: Path) -> None:
    from cntrain.core.checkpoint import read_checkpoint
    from cntrain.core.state import TrainState

    exp.run(_tiny(tmp_path, replay_rounds=0, max_steps=4, eval_every=4))
    first = tmp_path / "run" / "checkpoints" / "cnt.pt"
    cfg = _tiny(tmp_path, out=tmp_path / "tuned", replay_rounds=0, max_steps=2, eval_every=2, lr=1e-12,
                lr_final=1e-12, init_from=first)
    exp.run(cfg)
    kept = TrainState.from_dict(read_checkpoint(first)["state"]).best_params
    trainer = exp.make_trainer(cfg)
    saved = read_checkpoint(tmp_path / "tuned" / "checkpoints" / "cnt.pt")["ensemble"]
    trainer.ensemble.load_state_dict(saved)
    tuned = trainer.ensemble.stacked_state()
    for k, v in kept.items():  # a vanishing learning rate: the tuned run still holds its start
        torch.testing.assert_close(tuned[k], v, rtol=0, atol=1e-8)


@pytest.mark.parametrize("text, msg", [("100\n50\n", "line 2"), ("-1\n", "line 1: onset time -1"),
                                       ("x y\n", "line 1: cannot read 'x'")])
def test_bad_rhythm_file_fails_before_any_work(tmp_path: Path, text: str, msg: str) -> None:
    cfg = _tiny(tmp_path)
    assert cfg.rhythm_file is not None
    cfg.rhythm_file.write_text(text)
    with pytest.raises(ValueError, match=msg):
        exp.run(cfg)
    assert not (tmp_path / "run").exists()


def test_empty_performance_is_scored_as_defined(tmp_path: Path) -> None:
    cfg = _tiny(tmp_path, replay_rounds=0, max_steps=2, eval_every=2)
    assert cfg.rhythm_file is not None
    cfg.rhythm_file.write_text("# no onsets at all\n")
    results = exp.run(cfg)
    assert results["performance"]["onsets"] == 0
    scripted = results["rows"]["scripted"]
    assert scripted["real_onsets_played"] == 0 and scripted["real_plant_only"] == 1.0  # both empty


@pytest.mark.parametrize("bad", [{"n_networks": 1}, {"lr": 0.0}, {"test_duration_ms": 1100},
                                 {"replay_rounds": -1}, {"critic": "nope"}, {"headroom": 0.9},
                                 {"plant_spread": 1.0}, {"plant_max_delay_ms": -1},
                                 {"plant_spread": 0.2, "plant_groups": 5},
                                 {"plant_spread": 0.2, "plant_groups": 8, "plant_nominal_groups": 8},
                                 {"init_from": Path("no/such/cnt.pt")}, {"rebound_penalty": -1.0},
                                 {"rebound_ms": 0}, {"corner_spread": 1.0}, {"corner_delay_ms": -1},
                                 {"height_penalty": -0.5}, {"strict_weight": -1.0}, {"explore_sigma": -1.0},
                                 {"aim_ms": -5.0}, {"explore_samples": 2},
                                 {"explore_samples": 0, "explore_sigma": 2.0},
                                 {"corners": True, "plant_spread": 0.2, "plant_groups": 8}])
def test_bad_config_fails_before_any_work(tmp_path: Path, bad: dict) -> None:
    with pytest.raises(ValueError):
        exp.run(_tiny(tmp_path, **bad))
    assert not (tmp_path / "run").exists()


def test_unknown_budget() -> None:
    with pytest.raises(ValueError, match="unknown budget"):
        exp.config_for("huge")


def test_recipe_presets_set_the_readme_recipe_and_later_flags_win() -> None:
    quick = exp.config_for("quick", recipe="recommended")
    assert quick.recipe == "recommended"
    assert (quick.headroom, quick.rebound_penalty, quick.height_penalty, quick.corners, quick.validation,
            quick.explore_sigma, quick.aim_ms) == (1.5, 0.5, 0.5, True, "strict", 2.0, -1.0)
    assert quick.selection == "best"
    assert (quick.batch_size, quick.eval_every, quick.max_steps, quick.replay_rounds) == (128, 250, 2500, 4)
    assert (quick.n_val_rhythms, quick.n_val_metric) == (32, 32)
    paper = exp.config_for("paper", recipe="recommended")  # the 24-seed recipe of the README
    assert (paper.batch_size, paper.eval_every, paper.max_steps, paper.replay_rounds) == (128, 250, 10000, 19)
    assert (paper.corners, paper.aim_ms) == (True, -1.5)
    assert exp.config_for("quick", recipe="recommended", aim_ms=0.0, max_steps=7).aim_ms == 0.0
    plain = exp.config_for("quick")  # the paper recipe: every beyond-paper option off
    assert plain == exp.config_for("quick", recipe="paper") and plain.recipe == "paper"
    assert (plain.headroom, plain.rebound_penalty, plain.height_penalty, plain.corners, plain.explore_sigma,
            plain.aim_ms, plain.max_steps) == (1.0, 0.0, 0.0, False, 0.0, 0.0, 5000)
    assert plain.selection == "random"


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


def test_replay_metric_patterns_join_the_replayed_windows(tmp_path: Path) -> None:
    cfg = _tiny(tmp_path, replay_rounds=1, n_replay_rhythms=1)
    trainer = exp.make_trainer(cfg)
    plain = exp.replay_windows(trainer, cfg, 0)  # [N * rhythms * windows, 32]
    cfg2 = _tiny(tmp_path, replay_rounds=1, n_replay_rhythms=1, n_replay_metric=2)
    both = exp.replay_windows(trainer, cfg2, 0)
    windows = plain.shape[0] // cfg.n_networks  # one 10 s rhythm per network
    assert both.shape[0] == 3 * plain.shape[0]  # 1 random + 2 metric rhythms per network
    assert torch.equal(both[:windows], plain[:windows])  # the random rhythm comes first, unchanged
    tcfg = cfg.task
    pattern = exp.material.metric_patterns(2, tcfg, exp.REPLAY_METRIC_SEED + 1000 * cfg.seed, 10_000)[0]
    first = exp.material.to_grid([pattern], 10_000).view(-1, tcfg.bin_ms).amax(-1)[: tcfg.n_bins]
    assert torch.equal(both[windows, 2:2 + tcfg.n_bins], first)  # its first window's target bins
    exp.run(cfg2)
    assert "2 metric patterns per replay round" in (tmp_path / "run" / "table.md").read_text()


def test_bad_replay_metric(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--n-replay-metric must be >= 0"):
        exp.run(_tiny(tmp_path, n_replay_metric=-1))
    assert not (tmp_path / "run").exists()
