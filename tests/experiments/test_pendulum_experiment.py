import dataclasses
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

from cntrain import load
from cntrain.core.checkpoint import read_checkpoint
from cntrain.core.trainer import CollaborativeTrainer
from cntrain.experiments import pendulum as exp
from cntrain.tasks import pendulum as task

TINY = dict(hidden=(8, 8), max_steps=60, eval_every=30, batch_size=32, quiet=True, episodes=(3, 101))


@pytest.fixture(autouse=True)
def small_protocol(monkeypatch: pytest.MonkeyPatch) -> None:
    """The protocol's constants (validation sets, baselines' settings) at test size."""
    for name, value in {"N_VAL": 64, "N_VAL_EPISODES": 8, "PLANNER_POPULATION": 20, "PLANNER_ITERATIONS": 2,
                        "PLANNER_EPISODES": 2, "DP_GRID": (20, 21, 5), "SB3_STEPS": 40,
                        "ROLLOUT_CANDIDATES": 4}.items():
        monkeypatch.setattr(exp, name, value)


def _params(net: torch.nn.Module) -> list[torch.Tensor]:
    return list(net.state_dict().values())


def test_config_is_lean() -> None:
    names = [f.name for f in dataclasses.fields(exp.PendulumConfig)]
    assert len(names) <= 25 and {"resume", "selection", "test_rollout", "terminal_value"} <= set(names)


def test_writes_results_layout(tmp_path: Path) -> None:
    cfg = exp.config_for("quick", out=tmp_path / "run", methods=("cnt", "oracle", "planner", "dp"), **TINY)
    results = exp.run(cfg)
    out = tmp_path / "run"
    for name in ("results.json", "table.md", "curves.png", "config.json", "returns_hist.png", "theta_t.png",
                 "checkpoints/cnt.pt", "checkpoints/policy.pt", "checkpoints/oracle.pt"):
        assert (out / name).is_file(), name
    doc = json.loads((out / "results.json").read_text())
    keys = {"theta1", "theta2", "theta3", "oracle", "planner25", "dp"}
    assert set(doc["rows"]) == keys and set(doc["rows_100"]) == keys
    for key in ("rows", "rows_100", "chosen", "paper", "gap_to_planner_100", "train_wall_s", "wall_s",
                "config", "machine", "curves", "selection"):
        assert key in doc, key
    for row in doc["rows"].values():  # geomean of the costs <= their mean (AM-GM), std >= 0
        assert row["geomean"] >= row["mean"] - 1e-9 and row["std"] >= 0
    assert doc["rows"]["theta1"]["episodes"] == 101 and doc["rows_100"]["theta1"]["episodes"] == 100
    assert doc["rows"]["planner25"]["episodes"] == 2 and "best_window_mean" in doc["rows"]["dp"]
    assert set(doc["gap_to_planner_100"]) == {"theta1", "theta2", "theta3"}
    sel = doc["selection"]
    assert doc["chosen"] == f"theta{1 + sel['kept_sim_return'].index(max(sel['kept_sim_return']))}"
    assert doc["paper"]["table5_10000"]["ddpg"]["mean"] == -157.48
    assert set(doc["train_wall_s"]) == {"cnt", "oracle", "dp"}
    assert "planner25" in (out / "table.md").read_text() and results["rows"] == doc["rows"]


def test_same_seed_same_rows(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (5,), "methods": ("cnt",)}
    a = exp.run(exp.config_for("quick", out=tmp_path / "a", **kw))
    b = exp.run(exp.config_for("quick", out=tmp_path / "b", **kw))
    assert a["rows"] == b["rows"]


@pytest.mark.parametrize("recipe", ["paper", "recommended"])
def test_one_fit_with_val_score_equals_the_chunked_loop(tmp_path: Path, recipe: str) -> None:
    """The trainer's val_score hook and the chunked cosine give exactly what fitting chunk by chunk
    (each chunk its own cosine to lr_final) and keeping each network at its best simulated return
    after every chunk gives: the same kept networks, bit for bit, and the same pick."""
    cfg = exp.config_for("quick", recipe, out=tmp_path, **{**TINY, "max_steps": 100})
    (tmp_path / "checkpoints").mkdir()
    t = exp.pendulum_task(cfg)
    x_val = t.inputs(16, 0)
    res = exp.train_cnt(cfg, t, x_val)

    x0 = task.reset_states(8, torch.Generator().manual_seed(2_000_003 + cfg.seed))
    trainer = CollaborativeTrainer(t.make_network, t.critic, lr=cfg.lr, batch_size=cfg.batch_size,
                                   seed=cfg.seed, lr_schedule="cosine", lr_final=cfg.lr_final, quiet=True,
                                   explore_sigma=cfg.explore_sigma, explore_samples=cfg.explore_samples)
    best: list[tuple[float, torch.nn.Module | None]] = [(-math.inf, None)] * 3
    for stop in (30, 60, 90, 100):
        trainer.fit(t.sample, max_steps=stop, val_inputs=x_val, eval_every=30, patience=None)
        for i in range(3):
            net = trainer.ensemble.network(i)
            ret = float(task.simulate_episodes(net, x0, cfg.apply).mean())
            if ret > best[i][0]:
                best[i] = (ret, net)
    assert res.best_val == [b[0] for b in best]
    for (_, net), kept in zip(best, res.networks, strict=True):
        assert net is not None
        assert all(torch.equal(a, b) for a, b in zip(_params(net), _params(kept), strict=True))
    assert res.chosen == max(range(3), key=lambda i: best[i][0]) and res.history.step == [30, 60, 90, 100]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"methods": ("cnt", "ppo")}, "unknown"),
        ({"apply": 7}, "divide"),
        ({"apply": 30}, "apply"),
        ({"episodes": (0,)}, "episodes"),
        ({"lr_final": 1.0}, "lr-final"),
        ({"n_networks": 1}, "n-networks"),
        ({"terminal_weight": 0.0}, "terminal-weight"),
        ({"explore_sigma": -0.1}, "explore-sigma"),
        ({"explore_samples": 0, "explore_sigma": 0.3}, "explore-samples"),
        ({"explore_samples": 4}, "explore-samples"),  # draws without noise
        ({"overwrite": True, "resume": True}, "not both"),
    ],
)
def test_bad_config_fails_before_any_work(tmp_path: Path, override: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        exp.run(exp.config_for("quick", out=tmp_path / "run", **override))
    assert not (tmp_path / "run").exists()


def test_energy_terminal_value_trains_cnt_and_oracle(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt", "oracle")}
    energy = {"terminal_value": "energy", "terminal_weight": 3.0}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "e", **energy, **kw))
    plain = exp.run(exp.config_for("quick", out=tmp_path / "p", **kw))
    assert json.loads((tmp_path / "e" / "config.json").read_text())["terminal_value"] == "energy"
    for row in ("theta1", "oracle"):  # the critic the networks were ranked / trained by changed
        assert doc["rows"][row] != plain["rows"][row]


def test_selection_picks_the_inference_network(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",), "seed": 1}
    best = exp.run(exp.config_for("quick", out=tmp_path / "best", **kw))
    sel = best["selection"]
    assert sel["steps"] == [30, 60] and len(sel["sim_returns"]) == 2
    for i in range(3):
        per_step = [row[i] for row in sel["sim_returns"]]
        assert sel["kept_sim_return"][i] == max(per_step)
        assert sel["kept_step"][i] == sel["steps"][per_step.index(max(per_step))]
    assert best["chosen"] == f"theta{1 + sel['kept_sim_return'].index(max(sel['kept_sim_return']))}"

    rand = exp.run(exp.config_for("quick", out=tmp_path / "random", selection="random", **kw))
    pick = int(torch.randint(3, (1,), generator=torch.Generator().manual_seed(1)))  # the trainer's pick
    assert rand["chosen"] == f"theta{pick + 1}" and rand["rows"] == best["rows"]  # same training, other pick
    kept = read_checkpoint(tmp_path / "random" / "checkpoints" / "policy.pt")
    assert kept["chosen"] == pick and all(torch.equal(p, q) for p, q in zip(
        _params(kept["inference"]), _params(kept["networks"][pick]), strict=True))

    ens = exp.run(exp.config_for("quick", out=tmp_path / "ensemble", selection="ensemble", **kw))
    assert ens["chosen"] == "ensemble_average" and set(ens["rows"]) == {*best["rows"], "ensemble_average"}
    assert ens["rows"]["ensemble_average"] not in [best["rows"][k] for k in best["rows"]]
    average = load(tmp_path / "ensemble" / "checkpoints" / "policy.pt")
    again = task.run_episodes(task.network_planner(average), range(10_000, 10_003), apply=5)[0]
    assert float(np.mean(again)) == ens["rows"]["ensemble_average"]["mean"]


def test_policy_checkpoint_holds_the_scored_network(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",)}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "s", **kw))
    net = load(tmp_path / "s" / "checkpoints" / "policy.pt")
    again = task.run_episodes(task.network_planner(net), range(10_000, 10_003), apply=5)[0]
    assert float(np.mean(again)) == doc["rows"][doc["chosen"]]["mean"]


@pytest.mark.parametrize("at_step", [30, 40])
def test_ctrl_c_keeps_the_checkpoint_and_resume_finishes_the_same_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, at_step: int) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",)}
    whole = exp.run(exp.config_for("quick", out=tmp_path / "whole", **kw))
    calls = [0]
    sample = task.sample_states

    def interrupting(b: int, gen: torch.Generator, **kw: float) -> torch.Tensor:
        calls[0] += not kw  # the box: the validation states, then one batch per step
        if calls[0] == 1 + at_step and not kw:  # Ctrl-C during step at_step
            os.kill(os.getpid(), signal.SIGINT)
        return sample(b, gen, **kw)

    cfg = exp.config_for("quick", out=tmp_path / "cut", **kw)
    with monkeypatch.context() as m:
        m.setattr(task, "sample_states", interrupting)
        with pytest.raises(KeyboardInterrupt, match="checkpoint saved to"):
            exp.run(cfg)
    ck = tmp_path / "cut" / "checkpoints" / "cnt.pt"
    assert ck.is_file() and not (tmp_path / "cut" / "results.json").exists()
    assert read_checkpoint(ck)["state"]["step"] == at_step
    resumed = exp.run(dataclasses.replace(cfg, resume=True))
    last = [read_checkpoint(tmp_path / d / "checkpoints" / "cnt.pt")["ensemble"]
            for d in ("whole", "cut")]
    assert all(torch.equal(last[0][k], last[1][k]) for k in last[0])  # the same training, step for step
    if at_step % TINY["eval_every"] == 0:  # stopped on an evaluation: the same evaluations, the same run
        assert resumed["rows"] == whole["rows"] and resumed["selection"] == whole["selection"]
        a, b = (read_checkpoint(tmp_path / d / "checkpoints" / "policy.pt")["networks"]
                for d in ("whole", "cut"))
        assert all(torch.equal(p, q) for x, y in zip(a, b, strict=True)
                   for p, q in zip(_params(x), _params(y), strict=True))


def test_sb3_rows_train_and_save_their_models(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (2,), "methods": ("sac",)}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "a", **kw))
    assert set(doc["rows"]) == {"sac"} and doc["chosen"] is None and doc["train_wall_s"]["sac"] > 0
    assert (tmp_path / "a" / "checkpoints" / "sac.zip").is_file()


def test_recipe_recommended_adds_the_exploration_noise_and_later_flags_win() -> None:
    plain = exp.config_for("quick")
    assert (plain.recipe, plain.explore_sigma, plain.terminal_value) == ("paper", 0.0, "none")
    quick = exp.config_for("quick", recipe="recommended")
    paper = exp.config_for("paper", recipe="recommended")
    assert (quick.recipe, quick.explore_sigma, quick.explore_samples) == ("recommended", 0.3, 4)
    assert quick.max_steps == 24_000
    assert (quick.terminal_value, quick.terminal_weight) == ("energy", 100.0)
    assert (paper.explore_sigma, paper.explore_samples) == (0.3, 4)
    assert paper.max_steps == exp.config_for("paper").max_steps == 60_000
    assert (paper.terminal_value, paper.terminal_weight) == ("energy", 100.0)
    assert exp.config_for("quick", recipe="recommended", explore_sigma=1.0).explore_sigma == 1.0
    with pytest.raises(ValueError, match=r"unknown recipe 'fast'.*--recipe"):
        exp.config_for("quick", recipe="fast")


def test_explore_samples_reach_the_trainer_and_change_the_run(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",), "explore_sigma": 0.3}
    one = exp.run(exp.config_for("quick", out=tmp_path / "one", **kw))
    three = exp.run(exp.config_for("quick", out=tmp_path / "three", explore_samples=3, **kw))
    assert one["rows"] != three["rows"]
    assert json.loads((tmp_path / "three" / "config.json").read_text())["explore_samples"] == 3


def test_test_rollout_rows_fly_each_network_inside_the_rollout_algorithm(tmp_path: Path) -> None:
    kw = {**TINY, "episodes": (3,), "methods": ("cnt",)}
    doc = exp.run(exp.config_for("quick", out=tmp_path / "r", test_rollout=True, **kw))
    for i in (1, 2, 3):
        row, base = doc["rows"][f"theta{i}_rollout"], doc["rows"][f"theta{i}"]
        assert row["episodes"] == 3 and row["mean"] >= base["mean"] - 1.0  # gymnasium's float32 rounding
    assert "rollout algorithm" in (tmp_path / "r" / "table.md").read_text()
