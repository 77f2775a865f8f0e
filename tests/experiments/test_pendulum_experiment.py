import json
import math
from pathlib import Path

import pytest

from cntrain.experiments import pendulum as exp

TINY = dict(
    hidden=(8, 8),
    max_steps=60,
    eval_every=30,
    n_val=64,
    batch_size=32,
    quiet=True,
    episodes=(3, 120),
    planner_population=20,
    planner_iterations=2,
    planner_episodes=2,
    dp_grid=(20, 21, 5),
)


def test_writes_results_layout(tmp_path: Path) -> None:
    cfg = exp.config_for("quick", out=tmp_path / "run", methods=("cnt", "oracle", "planner", "dp"), **TINY)
    results = exp.run(cfg)
    out = tmp_path / "run"
    for name in (
        "results.json",
        "table.md",
        "curves.png",
        "config.json",
        "returns_hist.png",
        "theta_t.png",
        "checkpoints/cnt.pt",
        "checkpoints/policy.pt",
        "checkpoints/oracle.pt",
    ):
        assert (out / name).is_file(), name
    doc = json.loads((out / "results.json").read_text())
    keys = {"theta1", "theta2", "theta3", "oracle", "planner25", "dp"}
    assert keys <= set(doc["rows"]) and keys <= set(doc["rows_100"])
    assert {"theta1_replan1", "theta2_replan1", "theta3_replan1"} <= set(doc["rows"])
    for row in doc["rows"].values():
        assert set(row) >= {"mean", "std", "geomean", "episodes"} and row["mean"] < 0
    assert doc["rows"]["theta1"]["episodes"] == 120 and doc["rows_100"]["theta1"]["episodes"] == 100
    assert doc["rows"]["planner25"]["episodes"] == 2 and "best_window_mean" in doc["rows"]["dp"]
    assert doc["chosen"] in {"theta1", "theta2", "theta3"}
    assert doc["paper"]["table5_10000"]["ddpg"]["mean"] == -157.48
    assert "planner25" in (out / "table.md").read_text() and results["rows"] == doc["rows"]


def test_same_seed_same_rows(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (5,), "methods": ("cnt",)}
    a = exp.run(exp.config_for("quick", out=tmp_path / "a", **kw))
    b = exp.run(exp.config_for("quick", out=tmp_path / "b", **kw))
    assert a["rows"] == b["rows"]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"methods": ("cnt", "ppo")}, "unknown"),
        ({"apply": 7}, "divide"),
        ({"apply": 30}, "apply"),
        ({"episodes": (0,)}, "episodes"),
        ({"lr_final": 1.0}, "lr-final"),
        ({"train_states": "visited", "select_by": "critic"}, "select-by episodes"),
        ({"train_states": "reset", "mix_fraction": 1.0}, "mix-fraction"),
        ({"terminal_value": "rollout"}, "needs --terminal-policy"),
        ({"terminal_value": "learned", "terminal_policy": Path("no/such/policy.pt")}, "no such file"),
        ({"terminal_policy": Path("policy.pt")}, "needs --terminal-policy"),
        ({"terminal_weight": 0.0}, "terminal-weight"),
        ({"energy_target": 1.0}, "only with --terminal-value energy"),
        ({"terminal_value": "energy", "energy_target": math.nan}, "energy-target"),
        ({"terminal_value": "energy", "terminal_policy": Path("policy.pt")}, "needs --terminal-policy"),
        ({"init_from": Path("no/such/cnt.pt")}, "init-from"),
        ({"restarts": 0}, "restarts"),
        ({"explore_sigma": -0.1}, "explore-sigma"),
        ({"explore_samples": 0, "explore_sigma": 0.3}, "explore-samples"),
        ({"explore_samples": 4}, "explore-samples"),  # draws without noise
        ({"test_rollout": True, "rollout_candidates": 0}, "rollout-candidates"),
        ({"test_rollout": True, "rollout_sigma": -0.5}, "rollout-sigma"),
    ],
)
def test_bad_config_fails_before_any_work(tmp_path: Path, override: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        exp.run(exp.config_for("quick", out=tmp_path / "run", **override))
    assert not (tmp_path / "run").exists()


def test_terminal_value_and_raw_ranking_options_run(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (4,), "methods": ("cnt", "oracle")}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "t", terminal_value="dp", rank_on="raw", **kw))
    assert doc["train_wall_s"]["dp"] > 0 and "dp" not in doc["rows"]  # built for the critic, not scored
    assert all(doc["rows"][k]["mean"] < 0 for k in ("theta1", "oracle"))


def test_energy_terminal_value_trains_cnt_and_oracle(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt", "oracle")}
    energy = {"terminal_value": "energy", "terminal_weight": 3.0}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "e", **energy, **kw))
    plain = exp.run(exp.config_for("quick", out=tmp_path / "p", **kw))
    assert json.loads((tmp_path / "e" / "config.json").read_text())["terminal_value"] == "energy"
    assert doc["rows"]["theta1"] != plain["rows"]["theta1"]  # the critic the networks were ranked by changed


@pytest.mark.parametrize("kind", ["rollout", "learned"])
def test_rollout_and_learned_terminal_values_fine_tune_an_earlier_run(tmp_path: Path, kind: str) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",)}
    first = tmp_path / "base"
    exp.run(exp.config_for("quick", out=first, **kw))
    ck = first / "checkpoints"
    doc = exp.run(exp.config_for(
        "quick", out=tmp_path / kind, terminal_value=kind, terminal_policy=ck / "policy.pt",
        init_from=ck / "cnt.pt", terminal_steps_to_go=25, terminal_weight=0.5, **kw))
    assert all(doc["rows"][f"theta{i}"]["mean"] < 0 for i in (1, 2, 3))
    assert (tmp_path / kind / "terminal_value_fit.json").is_file() == (kind == "learned")


def test_restarts_keep_the_run_with_the_best_validation_return(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",), "n_val_episodes": 16}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "r", restarts=3, seed=4, **kw))
    rs = doc["restarts"]
    assert rs["seeds"] == [4, 5, 6]
    assert rs["picked_seed"] == rs["seeds"][rs["best_val"].index(max(rs["best_val"]))]
    assert max(doc["selection"]["kept_sim_return"]) == max(rs["best_val"])  # the picked run's record
    assert doc["train_wall_s"]["cnt"] == pytest.approx(sum(rs["wall_s"]))
    for name in ("cnt.pt", "cnt-seed5.pt", "cnt-seed6.pt"):
        assert (tmp_path / "r" / "checkpoints" / name).is_file()
    assert "best of 3 training seeds" in (tmp_path / "r" / "table.md").read_text()


def test_sb3_dir_is_reused_and_checked(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (2,), "methods": ("sac",), "sb3_steps": 40, "sb3_dir": tmp_path / "sb3"}
    a = exp.run(exp.config_for("quick", out=tmp_path / "a", **kw))
    stamp = (tmp_path / "sb3" / "sac.zip").stat().st_mtime_ns
    b = exp.run(exp.config_for("quick", out=tmp_path / "b", **kw))
    assert (tmp_path / "sb3" / "sac.zip").stat().st_mtime_ns == stamp  # loaded, not retrained
    assert a["rows"]["sac"] == b["rows"]["sac"] and a["train_wall_s"]["sac"] == b["train_wall_s"]["sac"]
    with pytest.raises(ValueError, match="another --sb3-dir"):
        exp.run(exp.config_for("quick", out=tmp_path / "c", **{**kw, "sb3_steps": 50}))


def test_select_by_episodes_keeps_each_network_at_its_best_simulated_return(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",), "n_val_episodes": 16}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "s", select_by="episodes", **kw))
    sel = doc["selection"]
    assert sel["steps"] == [30, 60] and len(sel["sim_returns"]) == 2
    for i in range(3):
        per_step = [row[i] for row in sel["sim_returns"]]
        assert sel["kept_sim_return"][i] == max(per_step)
        assert sel["kept_step"][i] == sel["steps"][per_step.index(max(per_step))]
    assert doc["chosen"] == f"theta{1 + sel['kept_sim_return'].index(max(sel['kept_sim_return']))}"


def test_policy_checkpoint_holds_the_scored_network(tmp_path: Path) -> None:
    import numpy as np

    from cntrain import load
    from cntrain.tasks import pendulum as task

    kw = {**TINY, "episodes": (3,), "methods": ("cnt",), "n_val_episodes": 8}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "s", **kw))
    net = load(tmp_path / "s" / "checkpoints" / "policy.pt")
    again = task.run_episodes(task.network_planner(net), range(10_000, 10_003), apply=5)[0]
    assert float(np.mean(again)) == doc["rows"][doc["chosen"]]["mean"]


def test_fit_selecting_by_episodes_stops_when_after_chunk_says_so() -> None:
    import torch

    from cntrain.core.trainer import CollaborativeTrainer
    from cntrain.tasks import pendulum as task

    cfg = exp.config_for("quick", **{**TINY, "n_val_episodes": 8})
    trainer = CollaborativeTrainer(lambda: task.make_policy(cfg.hidden, cfg.horizon), task.make_critic(),
                                   batch_size=cfg.batch_size, quiet=True)
    seen: list[torch.nn.Module] = []
    res, sel = exp.fit_selecting_by_episodes(cfg, trainer, task.sample_states(32, torch.Generator()),
                                             after_chunk=lambda net: seen.append(net) is None)
    assert sel["steps"] == [30] and trainer.step == 30 and len(seen) == 1
    assert res.network is res.networks[res.chosen] and len(res.networks) == 3


def test_visited_sampler_mixes_the_given_states_into_each_batch() -> None:
    import torch

    cfg = exp.config_for("quick", train_states="visited", mix_fraction=0.25)
    seen = torch.full((5, 3), 7.0)  # no real observation has a 7 in it
    x = exp._sampler(cfg, seen)(8, torch.Generator().manual_seed(0))
    assert x.shape == (8, 3) and bool((x[:2] == 7).all()) and bool((x[2:].abs() <= 8).all())
    assert int((x == 7).all(dim=1).sum()) == 2
    assert exp._sampler(cfg, None)(8, torch.Generator().manual_seed(0)).shape == (8, 3)  # first chunk


def test_reset_sampler_mixes_gymnasium_start_states() -> None:
    import torch

    from cntrain.tasks import pendulum as task

    cfg = exp.config_for("quick", train_states="reset", mix_fraction=0.5)
    _, thdot = task.obs_to_state(exp._sampler(cfg)(4000, torch.Generator().manual_seed(0)).double())
    assert float(thdot[:2000].abs().max()) <= 1.0 and float(thdot[2000:].abs().max()) > 7.0


def test_visited_training_states_run_and_are_deterministic(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",), "n_val_episodes": 8, "train_states": "visited"}
    a = exp.run(exp.config_for("quick", out=tmp_path / "a", **kw))
    b = exp.run(exp.config_for("quick", out=tmp_path / "b", **kw))
    c = exp.run(exp.config_for("quick", out=tmp_path / "c", **{**kw, "train_states": "uniform"}))
    assert a["rows"] == b["rows"] and a["rows"] != c["rows"]


def test_recipe_recommended_adds_the_exploration_noise_and_later_flags_win() -> None:
    plain = exp.config_for("quick")
    assert (plain.recipe, plain.explore_sigma) == ("paper", 0.0)
    quick = exp.config_for("quick", recipe="recommended")
    paper = exp.config_for("paper", recipe="recommended")
    assert (quick.recipe, quick.explore_sigma, quick.explore_samples) == ("recommended", 0.3, 4)
    assert quick.max_steps == 24_000
    assert (quick.terminal_value, quick.terminal_weight) == ("energy", 100.0)
    assert (paper.recipe, paper.explore_sigma, paper.explore_samples, paper.max_steps) == (
        "recommended", 0.3, 4, exp.config_for("paper").max_steps)
    assert (paper.terminal_value, paper.terminal_weight) == ("energy", 100.0)
    assert plain.terminal_value == "none"  # the paper's recipe keeps the 25-step critic
    assert exp.config_for("quick", recipe="recommended", explore_sigma=1.0).explore_sigma == 1.0
    with pytest.raises(ValueError, match=r"unknown recipe 'fast'.*--recipe"):
        exp.config_for("quick", recipe="fast")


def test_explore_samples_reach_the_trainer_and_change_the_run(tmp_path: Path) -> None:
    import json

    kw = {**TINY, "episodes": (3,), "methods": ("cnt",), "n_val_episodes": 8, "explore_sigma": 0.3}
    one = exp.run(exp.config_for("quick", out=tmp_path / "one", **kw))
    three = exp.run(exp.config_for("quick", out=tmp_path / "three", explore_samples=3, **kw))
    assert one["rows"] != three["rows"]
    assert json.loads((tmp_path / "three" / "config.json").read_text())["explore_samples"] == 3
    assert three["machine"]["cpu_capability"] == one["machine"]["cpu_capability"]


def test_test_rollout_rows_fly_each_network_inside_the_rollout_algorithm(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",), "n_val_episodes": 8}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "r", test_rollout=True, rollout_candidates=4, **kw))
    for i in (1, 2, 3):
        row, base = doc["rows"][f"theta{i}_rollout"], doc["rows"][f"theta{i}"]
        assert row["episodes"] == 3 and row["mean"] >= base["mean"] - 1.0  # gymnasium's float32 rounding
    assert "rollout algorithm" in (tmp_path / "r" / "table.md").read_text()
