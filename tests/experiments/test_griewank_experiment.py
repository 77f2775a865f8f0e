import json
from pathlib import Path

import pytest
import torch

import cntrain
from cntrain.core.ensemble import EnsembleAverage
from cntrain.experiments import griewank as exp
from cntrain.tasks import griewank as task

TINY = dict(hidden=(16, 16), max_steps=120, eval_every=40, n_val=200, n_test=500, quiet=True)


def test_writes_results_layout(tmp_path: Path) -> None:
    cfg = exp.config_for("quick", out=tmp_path / "run", seeds=2, **TINY)
    results = exp.run(cfg)
    out = tmp_path / "run"
    for name in ("results.json", "table.md", "curves.png", "config.json"):
        assert (out / name).is_file(), name
    doc = json.loads((out / "results.json").read_text())
    assert {"experiment", "budget", "metric", "unit", "rows", "paper", "wall_s", "config"} <= set(doc)
    assert doc["experiment"] == "griewank" and doc["budget"] == "quick"
    assert set(doc["rows"]) == {"phi", "theta1", "theta2", "theta3"}
    for row in doc["rows"].values():
        assert row["mean"] > 0 and row["std"] > 0 and len(row["per_seed"]) == 2
        assert "mean_across_seeds" in row and "std_across_seeds" in row
    assert doc["paper"]["phi"] == {"mean": 0.125, "std": 0.022}
    assert json.loads((out / "config.json").read_text())["hidden"] == [16, 16]
    table = (out / "table.md").read_text()
    assert "0.125" in table and "theta_3" in table
    assert results["rows"]["phi"]["mean"] == doc["rows"]["phi"]["mean"]
    assert (out / "checkpoints" / "cnt_seed1.pt").is_file()


def test_same_seed_same_numbers(tmp_path: Path) -> None:
    a = exp.run(exp.config_for("quick", out=tmp_path / "a", **TINY))
    b = exp.run(exp.config_for("quick", out=tmp_path / "b", **TINY))
    assert a["rows"] == b["rows"]


def test_resume_finished_run_gives_same_rows(tmp_path: Path) -> None:
    a = exp.run(exp.config_for("quick", out=tmp_path / "a", **TINY))
    b = exp.run(exp.config_for("quick", out=tmp_path / "a", resume=True, **TINY))
    assert a["rows"] == b["rows"]


def test_existing_output_needs_overwrite(tmp_path: Path) -> None:
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "keep.txt").write_text("x")
    with pytest.raises(ValueError, match="--overwrite"):
        exp.run(exp.config_for("quick", out=tmp_path / "run", **TINY))
    assert (tmp_path / "run" / "keep.txt").exists()


@pytest.mark.parametrize("bad", [{"n_networks": 1}, {"lr": 0.0}, {"batch_size": 0}, {"seeds": 0},
                                 {"patience": 0}, {"lr_final": 1.0}])
def test_bad_config_fails_before_any_work(tmp_path: Path, bad: dict) -> None:
    with pytest.raises(ValueError):
        exp.run(exp.config_for("quick", out=tmp_path / "run", **{**TINY, **bad}))
    assert not (tmp_path / "run").exists()


def test_unknown_budget() -> None:
    with pytest.raises(ValueError, match="unknown budget"):
        exp.config_for("huge")


def _nan_critic(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return torch.full(y.shape[:2], float("nan"))


def _raising_critic(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    raise RuntimeError("simulator crashed")


def _flat_critic(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return y.sum(dim=(0, 2))  # [B] instead of [N, B]


def _short_sampler(b: int, g: torch.Generator) -> torch.Tensor:
    return torch.zeros(b - 1, 1)


@pytest.mark.parametrize("name, fake, msg", [
    ("critic", _nan_critic, "non-finite"), ("critic", _raising_critic, "simulator crashed"),
    ("critic", _flat_critic, "shape"), ("sample", _short_sampler, "sampler must return"),
])
def test_failing_user_code_leaves_no_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str,
                                             fake: object, msg: str) -> None:
    monkeypatch.setattr(task, name, fake)
    with pytest.raises(ValueError, match=msg):
        exp.run(exp.config_for("quick", out=tmp_path / "run", **TINY))
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_quick_budget_thetas_within_25_percent_of_phi(tmp_path: Path) -> None:
    """The issue's quick-budget goal, on the real preset (about a minute on 2 cores)."""
    results = exp.run(exp.config_for("quick", out=tmp_path / "run", quiet=True))
    for name, ratio in results["ratio_to_phi"].items():
        assert ratio <= 1.25, (name, ratio)


def test_phi_sees_the_same_samples_as_cnt_when_cnt_stops_on_the_plateau(tmp_path: Path) -> None:
    # a high learning rate reaches the plateau within a few hundred steps
    cfg = exp.config_for("paper", out=tmp_path / "run", **{**TINY, "max_steps": 5000, "eval_every": 20},
                         patience=2, lr=3e-2)
    run = exp.run(cfg)["runs"][0]
    assert run["cnt_stop"] == "patience" and run["cnt_samples"] < 5000 * 256
    assert run["phi_samples"] == run["cnt_samples"]


def test_results_hold_the_curves_data(tmp_path: Path) -> None:
    doc = exp.run(exp.config_for("quick", out=tmp_path / "run", **TINY))
    curves = json.loads((tmp_path / "run" / "results.json").read_text())["runs"][0]["curves"]
    assert set(curves) == {"phi", "theta1", "theta2", "theta3"}
    samples, values = curves["theta1"]
    assert samples[-1] == doc["runs"][0]["cnt_samples"] and len(values) == len(samples)


@pytest.mark.parametrize("selection", ["random", "best", "ensemble"])
def test_selection_picks_the_kept_network(tmp_path: Path, selection: str) -> None:
    """random: the seeded draw (paper); best: the highest kept validation score; ensemble: the
    output average, reported as an extra row and saved as the checkpoint's inference network."""
    doc = exp.run(exp.config_for("quick", out=tmp_path / "run", selection=selection, seed=1, **TINY))
    run = doc["runs"][0]
    best_curve = [max(run["curves"][f"theta{i}"][1]) for i in (1, 2, 3)]
    drawn = int(torch.randint(3, (1,), generator=torch.Generator().manual_seed(1)))
    expected = drawn if selection == "random" else best_curve.index(max(best_curve))
    assert run["chosen"] == f"theta{expected + 1}"
    kept = cntrain.load(tmp_path / "run" / "checkpoints" / "cnt_seed1.pt")
    averaged = selection == "ensemble"
    assert ("ensemble_average" in doc["rows"]) == averaged == isinstance(kept, EnsembleAverage)
    errors = task.abs_errors(kept, task.test_inputs(TINY["n_test"]))
    name = "ensemble_average" if selection == "ensemble" else run["chosen"]
    assert float(errors.mean()) == pytest.approx(doc["rows"][name]["mean"], rel=1e-6)
    if selection == "ensemble":
        assert "output average of the 3" in (tmp_path / "run" / "table.md").read_text()
        average = doc["rows"]["ensemble_average"]["mean"]
        assert all(average != doc["rows"][f"theta{i}"]["mean"] for i in (1, 2, 3))
