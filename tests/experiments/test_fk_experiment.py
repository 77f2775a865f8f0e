import json
from pathlib import Path

import pytest

from cntrain.experiments import fk as exp

TINY = dict(hidden=(16, 16), max_steps=60, eval_every=20, n_val=100, n_test=200, quiet=True)


def test_writes_results_layout_in_cm(tmp_path: Path) -> None:
    doc = exp.run(exp.config_for("quick", out=tmp_path / "run", **TINY))
    out = tmp_path / "run"
    for name in ("results.json", "table.md", "curves.png", "config.json", "checkpoints/cnt.pt"):
        assert (out / name).is_file(), name
    saved = json.loads((out / "results.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(doc["rows"]))
    assert set(doc["rows"]) == {"phi", "theta1", "theta2", "theta3"} and doc["unit"] == "cm"
    assert all(5 < r["mean"] < 200 for r in doc["rows"].values())  # 60 steps: centimetres to decimetres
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
