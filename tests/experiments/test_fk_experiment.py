import dataclasses
import json
from pathlib import Path

import pytest
import torch

import cntrain
from cntrain.core.checkpoint import read_checkpoint
from cntrain.core.ensemble import EnsembleAverage
from cntrain.experiments import fk as exp
from cntrain.tasks.base import Task
from cntrain.tasks.ik import fk_task
from cntrain.tasks.kinematics import sawyer

TINY = dict(hidden=(16, 16), max_steps=60, eval_every=20, n_val=100, n_test=200, quiet=True)


def test_writes_results_layout_in_cm(tmp_path: Path) -> None:
    doc = exp.run(exp.config_for("quick", out=tmp_path / "run", **TINY))
    out = tmp_path / "run"
    for name in ("results.json", "table.md", "curves.png", "config.json", "checkpoints/cnt.pt"):
        assert (out / name).is_file(), name
    saved = json.loads((out / "results.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(doc["rows"]))
    assert set(doc["rows"]) == {"phi", "theta1", "theta2", "theta3"} and doc["unit"] == "cm"
    t = fk_task(sawyer(), TINY["hidden"], TINY["n_test"])
    assert t.evaluate is not None
    torch.manual_seed(0)  # phi's and theta_1's initialisation for seed 0
    untrained = t.evaluate(t.make_network())["mean"]  # 71.2 cm; after 60 steps 62-66 cm
    assert all(5 < r["mean"] < 0.97 * untrained for r in doc["rows"].values()), (untrained, doc["rows"])
    assert doc["paper"]["phi"] == {"mean": 3.57, "std": 0.41}
    run = doc["runs"][0]
    assert run["phi_samples"] == run["cnt_samples"] == 60 * 256
    assert "3.570" in (out / "table.md").read_text()


def test_same_seed_same_numbers(tmp_path: Path) -> None:
    a = exp.run(exp.config_for("quick", out=tmp_path / "a", **TINY))
    b = exp.run(exp.config_for("quick", out=tmp_path / "b", **TINY))
    assert a["rows"] == b["rows"]


@pytest.mark.parametrize("bad", [{"n_networks": 1}, {"lr": 0.0}, {"hidden": ()}, {"ee": "nowhere"}])
def test_bad_config_fails_before_any_work(tmp_path: Path, bad: dict) -> None:
    with pytest.raises(ValueError):
        exp.run(exp.config_for("quick", out=tmp_path / "run", **{**TINY, **bad}))
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_thetas_within_15_percent_of_phi_at_40k_steps(tmp_path: Path) -> None:
    """The issue's FK goal (within 15%), met with 40,000 steps (about 10 minutes here; the
    10,000-step quick preset leaves CNT 25-27% behind, see the README)."""
    results = exp.run(exp.config_for("quick", out=tmp_path / "run", quiet=True, max_steps=40_000,
                                     eval_every=1000))
    for name, ratio in results["ratio_to_phi"].items():
        assert ratio <= 1.15, (name, ratio)


def _interrupt_at_step(monkeypatch: pytest.MonkeyPatch, step: int) -> None:
    """Ctrl-C before CNT's training batch number ``step`` (the trainer saves its checkpoint)."""
    real = exp.fk_task
    calls = []

    def fk_task(*args: object, **kwargs: object) -> Task:
        t = real(*args, **kwargs)  # type: ignore[arg-type]

        def sample(b: int, g: torch.Generator) -> torch.Tensor:
            if b == 256:
                calls.append(b)
                if len(calls) == step:
                    raise KeyboardInterrupt
            return t.sample(b, g)
        return dataclasses.replace(t, sample=sample)

    monkeypatch.setattr(exp, "fk_task", fk_task)


def test_interrupted_run_resumes_to_the_same_numbers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    straight = exp.run(exp.config_for("quick", out=tmp_path / "a", **TINY))
    with monkeypatch.context() as m:
        _interrupt_at_step(m, 35)
        with pytest.raises(KeyboardInterrupt, match="checkpoint saved to"):
            exp.run(exp.config_for("quick", out=tmp_path / "b", **TINY))
    assert read_checkpoint(tmp_path / "b" / "checkpoints" / "cnt.pt")["state"]["step"] == 34
    assert not (tmp_path / "b" / "results.json").exists()
    resumed = exp.run(exp.config_for("quick", out=tmp_path / "b", resume=True, **TINY))
    assert resumed["rows"] == straight["rows"]
    again = exp.run(exp.config_for("quick", out=tmp_path / "b", resume=True, **TINY))  # reads phi.pt
    assert again["rows"] == straight["rows"]


@pytest.mark.parametrize("selection", ["random", "best", "ensemble"])
def test_selection_picks_the_kept_network(tmp_path: Path, selection: str) -> None:
    doc = exp.run(exp.config_for("quick", out=tmp_path / "run", selection=selection, seed=2, **TINY))
    run = doc["runs"][0]
    best_curve = [max(run["curves"][f"theta{i}"][1]) for i in (1, 2, 3)]
    drawn = int(torch.randint(3, (1,), generator=torch.Generator().manual_seed(2)))
    expected = drawn if selection == "random" else best_curve.index(max(best_curve))
    assert run["chosen"] == f"theta{expected + 1}"
    kept = cntrain.load(tmp_path / "run" / "checkpoints" / "cnt.pt")
    averaged = selection == "ensemble"
    assert ("ensemble_average" in doc["rows"]) == averaged == isinstance(kept, EnsembleAverage)
    t = fk_task(sawyer(), TINY["hidden"], TINY["n_test"])
    assert t.evaluate is not None
    name = "ensemble_average" if selection == "ensemble" else run["chosen"]
    assert t.evaluate(kept)["mean"] == pytest.approx(doc["rows"][name]["mean"], rel=1e-6)
