"""`cntrain reproduce reacher`: a tiny run end to end, and bad settings refused before any work."""

import dataclasses
import json
from pathlib import Path

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("stable_baselines3")

from cntrain.experiments import load_experiment  # noqa: E402
from cntrain.experiments import reacher as exp  # noqa: E402

TINY = dict(hidden=(8,), max_steps=4, eval_every=2, batch_size=4, episodes=2, val_episodes=2,
            explore_samples=2, sb3_steps=30, sb3_learning_starts=10, planner_population=8,
            planner_iterations=1, quiet=True)


def test_registered_with_a_lean_config() -> None:
    e = load_experiment("reacher")
    assert e.config is exp.ReacherConfig and e.run is exp.run
    fields = [f.name for f in dataclasses.fields(exp.ReacherConfig)]
    assert len(fields) <= 30 and {"horizon", "apply", "eval_seed", "episodes", "sb3_steps"} <= set(fields)
    assert exp.config_for("quick").max_steps < exp.config_for("paper").max_steps


def test_tiny_run_without_sb3(tmp_path: Path) -> None:
    """CNT and the planner: rows, files, the chosen network (the default suite's end-to-end run)."""
    out = tmp_path / "run"
    res = exp.run(exp.config_for("quick", out=out, methods=("cnt", "planner"), **TINY))
    assert set(res["rows"]) == {"theta1", "theta2", "theta3", "planner"}
    assert res["chosen"] in {"theta1", "theta2", "theta3"} and set(res["cpu_s"]) == {"cnt", "planner"}
    assert res["goals"]["cnt_mean_ge_sac"] is None and res["goals"]["cnt_within_5pct_of_planner"] is not None
    for name in ("results.json", "table.md", "config.json", "curves.png", "checkpoints/policy.pt"):
        assert (out / name).is_file(), name


@pytest.mark.slow  # ~8 s at load 4, on top of the default run above
def test_tiny_run_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every method, SB3 rows at a handful of steps."""
    monkeypatch.setattr(exp, "SB3_CURVE_POINTS", 1)
    out = tmp_path / "run"
    res = exp.run(exp.config_for("quick", out=out, **TINY))
    rows = {"theta1", "theta2", "theta3", "sac", "td3", "planner"}
    assert set(res["rows"]) == rows and all(r["episodes"] == 2 for r in res["rows"].values())
    assert res["chosen"] in {"theta1", "theta2", "theta3"}
    assert set(res["train_wall_s"]) == {"cnt", "sac", "td3", "planner"}
    assert res["gap_to_planner"]["planner"] == 0.0 and set(res["goals"]) == {
        "cnt_mean_ge_sac", "cnt_wall_le_sac", "cnt_cpu_le_sac", "cnt_within_5pct_of_planner"}
    assert set(res["cpu_s"]) == {"cnt", "sac", "td3", "planner"} and min(res["cpu_s"].values()) > 0
    for name in ("results.json", "table.md", "config.json", "curves.png", "returns_hist.png",
                 "checkpoints/cnt.pt", "checkpoints/policy.pt", "checkpoints/sac.zip", "checkpoints/td3.zip"):
        assert (out / name).is_file(), name
    saved = json.loads((out / "results.json").read_text())
    assert saved["rows"]["sac"]["mean"] == pytest.approx(res["rows"]["sac"]["mean"])
    assert saved["eval_seeds"] == [10_000, 10_001]
    table = (out / "table.md").read_text()
    assert "(chosen)" in table and "SAC (SB3)" in table and "planner" in table
    assert len(saved["curves"]["theta1"][0]) == len(saved["curves"]["theta1"][1]) >= 2


@pytest.mark.parametrize(("change", "flag"), [
    ({"apply": 11}, "--apply"),
    ({"horizon": 0}, "--horizon"),
    ({"methods": ("cnt", "ppo")}, "--methods"),
    ({"episodes": 0}, "--episodes"),
    ({"eval_seed": -1}, "--eval-seed"),
    ({"n_networks": 1}, "--n-networks"),
    ({"explore_sigma": 0.0, "explore_samples": 3}, "--explore-samples"),
    ({"reset_fraction": 1.5}, "--reset-fraction"),
    ({"threads": 0}, "--threads"),
    ({"sb3_learning_starts": 10, "sb3_steps": 10}, "--sb3-learning-starts"),
    ({"planner_population": 2}, "--planner-population"),
    ({"terminal_weight": -1.0}, "--terminal-weight"),
    ({"budget": "huge"}, "budget"),
])
def test_bad_values_rejected_before_work(tmp_path: Path, change: dict, flag: str) -> None:
    cfg = dataclasses.replace(exp.config_for("quick", out=tmp_path / "run"), **change)
    with pytest.raises(ValueError, match=flag):
        exp.run(cfg)
    assert not (tmp_path / "run").exists()
