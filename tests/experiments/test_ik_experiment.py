import dataclasses
import json
from pathlib import Path

import pytest
import torch

import cntrain
from cntrain.core.checkpoint import read_checkpoint
from cntrain.core.ensemble import EnsembleAverage
from cntrain.experiments import ik as exp
from cntrain.tasks import ik as ik_task_module
from cntrain.tasks.base import Task

TINY = dict(sizes=(8,), depth=1, max_steps=20, baseline_steps=10, ensemble_steps=5, ensemble_parts=2,
            eval_every=10, n_val=50, n_test=60, n_paper_test=10, jacobian_retries=1, jacobian_iterations=5,
            quiet=True)


def test_writes_results_layout(tiny_ik_run: dict) -> None:
    out: Path = tiny_ik_run["out"]
    for name in ("results.json", "table.md", "curves_16.png", "config.json"):
        assert (out / name).is_file(), name
    doc = json.loads((out / "results.json").read_text())
    assert doc["experiment"] == "ik" and doc["unit"] == "cm" and doc["budget"] == "quick"
    expected = {f"{m}@16" for m in ("phi", "ensemble", "oracle", "theta1", "theta2", "theta3", "cnt_best")}
    expected |= {"jacobian"}
    assert set(doc["rows"]) == expected
    for row in doc["rows"].values():
        assert {"mean", "std", "mean_vs_jacobian", "within_1cm", "within_1mm", "first50"} <= set(row)
    jac = doc["rows"]["jacobian"]
    assert jac["success_rate"] > 0.9 and jac["mean"] < 0.1 and jac["within_1mm"] == jac["success_rate"]
    assert jac["mean_vs_jacobian"] == 0.0 and jac["first50"]["mean"] <= 0.1
    for name in ("theta1@16", "phi@16", "ensemble@16"):  # 120 steps or fewer: no target within 1 cm
        assert doc["rows"][name]["within_1mm"] == 0 and doc["rows"][name]["within_1cm"] < 0.02, name
    assert doc["rows"]["theta1@16"]["mean"] > 1.0  # 120 steps of a 16-wide net: far from solved
    best, thetas = doc["rows"]["cnt_best@16"], [doc["rows"][f"theta{i}@16"] for i in (1, 2, 3)]
    assert best["mean"] <= min(t["mean"] for t in thetas) + 1e-9  # per target the closest of the three
    assert best["within_1cm"] >= max(t["within_1cm"] for t in thetas)
    assert doc["paper"]["theta1@3000"] == {"mean": 0.56, "std": 0.18}
    table = (out / "table.md").read_text()
    assert "theta_2 (CNT) [16]*2" in table and "best of the 3 per target" in table
    assert "Jacobian IK" in table and "vs Jacobian, 50" in table
    for name in ("cnt@16", "theta@16", "cnt_best@16", "phi@16", "oracle@16", "ensemble@16"):
        assert (out / "checkpoints" / f"{name}.pt").is_file(), name


def test_only_some_methods(tmp_path: Path) -> None:
    doc = exp.run(exp.config_for("quick", out=tmp_path / "r", methods=("phi",), **TINY))
    assert set(doc["rows"]) == {"phi@8", "jacobian"}
    steps = next(line for line in (tmp_path / "r" / "table.md").read_text().splitlines() if "Steps:" in line)
    assert "phi" in steps and "CNT" not in steps and "ensemble" not in steps  # only what was trained


@pytest.mark.parametrize("bad, msg", [({"sizes": ()}, "--sizes"), ({"n_networks": 1}, "n-networks"),
                                      ({"lr": 0.0}, "--lr"), ({"ensemble_joint": 7}, "ensemble-joint"),
                                      ({"n_paper_test": 100}, "n-paper-test"),
                                      ({"urdf": Path("/nonexistent.urdf"), "ee": "x"}, "does not exist")])
def test_bad_config_fails_before_any_work(tmp_path: Path, bad: dict, msg: str) -> None:
    with pytest.raises((ValueError, FileNotFoundError), match=msg):
        exp.run(exp.config_for("quick", out=tmp_path / "r", **{**TINY, **bad}))
    assert not (tmp_path / "r").exists()


def test_quick_preset_is_the_200_wide_network() -> None:
    cfg = exp.config_for("quick")
    assert cfg.sizes == (200,) and cfg.depth == 3 and cfg.lr_schedule == "cosine" and cfg.max_steps == 10_000
    assert exp.config_for("paper").sizes == (200, 1000, 3000)


@pytest.mark.slow
def test_quick_budget_goal(tmp_path: Path) -> None:
    """The issue's quick-budget goal on the real preset (about 4-8 minutes here): CNT [200]*3
    <= 2.5 cm and below phi and the ensemble."""
    rows = exp.run(exp.config_for("quick", out=tmp_path / "run", quiet=True))["rows"]
    for i in (1, 2, 3):
        cnt = rows[f"theta{i}@200"]["mean"]
        assert cnt <= 2.5 and cnt < rows["phi@200"]["mean"] and cnt < rows["ensemble@200"]["mean"]


def test_other_serial_chain(tmp_path: Path) -> None:
    from tests.tasks.test_kinematics import TWO_LINK

    (tmp_path / "arm.urdf").write_text(TWO_LINK)
    doc = exp.run(exp.config_for("quick", out=tmp_path / "r", urdf=tmp_path / "arm.urdf", ee="tip",
                                 **{**TINY, "ensemble_joint": 2, "jacobian_retries": 2,
                                    "jacobian_iterations": 30}))
    assert doc["chain"]["joints"] == ["j1", "j2", "j3"] and doc["rows"]["jacobian"]["success_rate"] > 0.9
    assert "theta1@8" in doc["rows"]


def test_learning_rate_shrinks_with_width_beyond_lr_width() -> None:
    cfg = exp.config_for("paper")
    assert [exp.lr_at(cfg, w) for w in (100, 200)] == [1e-3, 1e-3]  # narrower networks keep lr
    assert exp.lr_at(cfg, 1000) == pytest.approx(2e-4) and exp.lr_at(cfg, 3000) == pytest.approx(1e-3 / 15)
    assert exp.lr_at(exp.config_for("paper", lr_width=None), 3000) == 1e-3


def test_each_width_trains_at_its_scaled_rate(tmp_path: Path) -> None:
    from cntrain.core.checkpoint import read_checkpoint

    exp.run(exp.config_for("quick", out=tmp_path / "r", methods=("cnt",),
                           **{**TINY, "sizes": (8, 16), "lr_width": 8, "lr_final": 7e-4}))
    for width, lr, final in ((8, 1e-3, 7e-4), (16, 5e-4, 5e-4)):  # lr_final capped at the scaled rate
        config = read_checkpoint(tmp_path / "r" / "checkpoints" / f"cnt@{width}.pt")["config"]
        assert config["lr"] == pytest.approx(lr) and config["lr_final"] == pytest.approx(final)
    steps = next(line for line in (tmp_path / "r" / "table.md").read_text().splitlines() if "Steps:" in line)
    assert "0.001 at [8], 0.0005 at [16] (= 0.001 x 8 / width)" in steps


def _interrupt_at_step(monkeypatch: pytest.MonkeyPatch, step: int) -> None:
    """Ctrl-C before CNT's training batch number ``step`` (the trainer saves its checkpoint)."""
    real = ik_task_module.ik_task
    calls = []

    def ik_task(*args: object, **kwargs: object) -> Task:
        t = real(*args, **kwargs)  # type: ignore[arg-type]

        def sample(b: int, g: torch.Generator) -> torch.Tensor:
            if b == 256:
                calls.append(b)
                if len(calls) == step:
                    raise KeyboardInterrupt
            return t.sample(b, g)
        return dataclasses.replace(t, sample=sample)

    monkeypatch.setattr(ik_task_module, "ik_task", ik_task)


def test_interrupted_run_resumes_to_the_same_numbers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    kw = {**TINY, "max_steps": 30, "eval_every": 5}  # CNT checkpoints every 25 steps
    straight = exp.run(exp.config_for("quick", out=tmp_path / "a", **kw))
    with monkeypatch.context() as m:
        _interrupt_at_step(m, 28)
        with pytest.raises(KeyboardInterrupt, match="checkpoint saved to"):
            exp.run(exp.config_for("quick", out=tmp_path / "b", **kw))
    assert read_checkpoint(tmp_path / "b" / "checkpoints" / "cnt@8.pt")["state"]["step"] == 27
    assert not (tmp_path / "b" / "checkpoints" / "phi@8.pt").exists()
    resumed = exp.run(exp.config_for("quick", out=tmp_path / "b", resume=True, **kw))
    drop = {"seconds_per_solution"}  # Jacobian IK's wall time
    assert {k: {f: v for f, v in r.items() if f not in drop} for k, r in resumed["rows"].items()} == \
        {k: {f: v for f, v in r.items() if f not in drop} for k, r in straight["rows"].items()}
    again = exp.run(exp.config_for("quick", out=tmp_path / "b", resume=True, **kw))  # baselines read back
    assert again["rows"]["phi@8"] == straight["rows"]["phi@8"]
    assert again["rows"]["ensemble@8"] == straight["rows"]["ensemble@8"]
    assert again["runs"]["8"]["samples"] == straight["runs"]["8"]["samples"]


@pytest.mark.parametrize("selection", ["random", "best", "ensemble"])
def test_selection_picks_the_kept_network(tmp_path: Path, selection: str) -> None:
    doc = exp.run(exp.config_for("quick", out=tmp_path / "r", methods=("cnt",), selection=selection, seed=3,
                                 **TINY))
    run = doc["runs"]["8"]
    best_curve = [max(run["curves"][f"theta{i}"][1]) for i in (1, 2, 3)]
    drawn = int(torch.randint(3, (1,), generator=torch.Generator().manual_seed(3)))
    expected = drawn if selection == "random" else best_curve.index(max(best_curve))
    assert run["chosen"] == f"theta{expected + 1}"
    kept = cntrain.load(tmp_path / "r" / "checkpoints" / "theta@8.pt")
    assert ("cnt_average@8" in doc["rows"]) == (selection == "ensemble") == isinstance(kept, EnsembleAverage)
    name = "cnt_average@8" if selection == "ensemble" else f"{run['chosen']}@8"
    chain = exp.load_chain(None, None)
    x = ik_task_module.target_sampler(chain)(TINY["n_test"], torch.Generator().manual_seed(2019))
    _, err = ik_task_module.reach_errors(kept, chain, x)
    assert 100 * float(err.double().mean()) == pytest.approx(doc["rows"][name]["mean"], rel=1e-6)
    table = (tmp_path / "r" / "table.md").read_text()
    assert (selection == "ensemble") == ("average's row cnt_average" in table)
