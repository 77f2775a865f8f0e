"""Validation of the drum experiment: the strict closed-loop cosine or the critic score."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from cntrain.experiments import drum as exp


def _tiny(tmp_path: Path, **kw: object) -> exp.DrumExperimentConfig:
    base = dict(out=tmp_path / "run", hidden=(8,), max_steps=8, eval_every=4, n_train_rhythms=4,
                n_val_rhythms=1, n_val_metric=1, n_test_random=1, n_test_metric=1, test_duration_ms=2000,
                replay_rounds=0, quiet=True, batch_size=32)
    return exp.config_for("quick", **{**base, **kw})


@pytest.mark.parametrize("validation", ["strict", "critic", "robust", "worst", "floor"])
def test_validation_curves(tmp_path: Path, validation: str) -> None:
    results = exp.run(_tiny(tmp_path, validation=validation))
    curve = results["curves"]["theta1"][1]
    assert len(curve) == 2  # steps 4 and 8
    if validation != "critic":  # cosines of the networks playing 2 validation rhythms
        low = -1.0 if validation == "floor" else 0.0  # a cosine less a shortfall of at most 0.95
        assert all(low <= v <= 1.0 for v in curve)
    doc = json.loads((tmp_path / "run" / "results.json").read_text())
    assert doc["config"]["validation"] == validation


def test_strict_validation_scores_the_networks_playing_the_rhythms(tmp_path: Path) -> None:
    cfg = _tiny(tmp_path)
    rhythms = (exp.material.random_rhythms(1, cfg.task, seed=2000)[0]
               + exp.material.metric_patterns(1, cfg.task, 2001))
    trainer = exp.CollaborativeTrainer(lambda: exp.task.make_network(cfg.task, (8,), "conv"),
                                       exp.task.make_critic(cfg.task), backend="loop", quiet=True,
                                       val_score=exp.strict_val_score(rhythms, cfg.task))
    nets = trainer.ensemble.networks()
    expected, _ = exp.sim_cosines(nets, rhythms, cfg.task)
    assert trainer.validate(exp.torch.zeros(1, 32)) == pytest.approx([sum(c) / 2 for c in expected])


def test_robust_validation_is_the_mean_over_the_nominal_and_corner_plants(tmp_path: Path) -> None:
    cfg = _tiny(tmp_path)
    rhythms = exp.material.random_rhythms(1, cfg.task, seed=2000)[0]
    plants = [cfg.task.plant, *exp.task.PlantCorners(0.2, 2).plants(cfg.task.plant)]
    nets = [exp.StrokeController(cfg.task)]  # timed by the nominal model: its score differs per plant
    scripted = [exp.sim_cosines(nets, rhythms, cfg.task, p)[0][0][0] for p in plants]
    assert scripted[0] > 0.99 and min(scripted[1:]) < 0.9
    robust = exp.strict_val_score(rhythms, cfg.task, plants)(nets)
    assert robust == pytest.approx([sum(scripted) / 3])
    assert exp.strict_val_score(rhythms, cfg.task)(nets) == pytest.approx([scripted[0]])


def test_bad_validation_choice(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="validation"):
        exp.run(_tiny(tmp_path, validation="nope"))


def test_plant_score_rules_on_hand_computed_values() -> None:
    per_plant = np.array([[0.99, 0.80, 0.97],   # accurate, fragile on the slow corner
                          [0.95, 0.96, 0.98]])  # less accurate, robust
    assert exp.combine_plant_scores(per_plant, "strict") == pytest.approx([0.99, 0.95])
    assert exp.combine_plant_scores(per_plant, "robust") == pytest.approx([2.76 / 3, 2.89 / 3])
    assert exp.combine_plant_scores(per_plant, "worst") == pytest.approx([0.80, 0.95])
    # floor 0.95: the first loses its corner's shortfall 0.15, the second none
    assert exp.combine_plant_scores(per_plant, "floor", 0.95) == pytest.approx([0.84, 0.95])
    assert exp.combine_plant_scores(per_plant, "floor", 0.80) == pytest.approx([0.99, 0.95])
    with pytest.raises(ValueError, match="corners"):
        exp.combine_plant_scores(per_plant[:, :1], "floor")


def test_validation_history_records_every_validation_and_its_parameters(tmp_path: Path) -> None:
    cfg = _tiny(tmp_path, validation="floor", robust_floor=0.9, validation_history=True, selection="best")
    results = exp.run(cfg)
    doc = torch.load(tmp_path / "run" / "checkpoints" / "validation_history.pt", weights_only=False)
    scores = np.array(doc["scores"])
    assert scores.shape == (2, 3, 3)  # validations at steps 4 and 8, networks, plants
    curve = np.array([results["curves"][f"theta{i + 1}"][1] for i in range(3)]).T  # [validations, networks]
    assert curve == pytest.approx(np.stack([exp.combine_plant_scores(s, "floor", 0.9) for s in scores]))
    # a recorded network replays to its recorded nominal cosine
    rhythms = (exp.material.random_rhythms(1, cfg.task, seed=2000)[0]
               + exp.material.metric_patterns(1, cfg.task, 2001))
    net = exp.policy_network(cfg, doc["params"][1][2])
    assert exp.strict_val_score(rhythms, cfg.task)([net]) == pytest.approx([scores[1, 2, 0]])
    kept = curve.max(axis=0)
    # --selection best: the first highest kept score (the paper's random pick for seed 0 is theta3)
    assert results["chosen"] == f"theta{int(np.argmax(kept)) + 1}"


def test_validation_history_needs_a_cosine_rule_and_a_fresh_run(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="validation-history"):
        exp.run(_tiny(tmp_path, validation="critic", validation_history=True))
    with pytest.raises(ValueError, match="resume"):
        exp.run(_tiny(tmp_path, validation_history=True, resume=True))
    with pytest.raises(ValueError, match="robust-floor"):
        exp.run(_tiny(tmp_path, validation="floor", robust_floor=1.5))
    assert not (tmp_path / "run").exists()  # refused before any output


def test_history_records_the_per_plant_cosines_that_the_rule_combines(tmp_path: Path) -> None:
    cfg = _tiny(tmp_path)
    rhythms = exp.material.random_rhythms(1, cfg.task, seed=2000)[0]
    plants = [cfg.task.plant, *exp.task.PlantCorners(0.2, 2).plants(cfg.task.plant)]
    class Scripted(torch.nn.Module):  # the history keeps state dicts: the controller as a module
        def __init__(self) -> None:
            super().__init__()
            self.controller = exp.StrokeController(cfg.task)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.controller(x)  # type: ignore[no-any-return]

    nets: list[torch.nn.Module] = [Scripted()]  # timed by the nominal model: its score differs per plant
    per_plant = [exp.sim_cosines(nets, rhythms, cfg.task, p)[0][0][0] for p in plants]
    assert per_plant[0] > 0.99 and min(per_plant[1:]) < 0.9  # so the floor docks something
    history = exp.ValidationHistory()
    score = exp.strict_val_score(rhythms, cfg.task, plants, "floor", 0.95, history)(nets)
    assert len(history.scores) == 1 and history.scores[0][0] == pytest.approx(per_plant)
    assert score == pytest.approx([per_plant[0] - (0.95 - min(per_plant[1:]))])
