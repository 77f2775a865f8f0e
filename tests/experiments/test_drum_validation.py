"""Validation of the drum experiment: the strict closed-loop cosine or the critic score."""

import json
from pathlib import Path

import pytest

from cntrain.experiments import drum as exp


def _tiny(tmp_path: Path, **kw: object) -> exp.DrumExperimentConfig:
    base = dict(out=tmp_path / "run", hidden=(8,), max_steps=8, eval_every=4, n_train_rhythms=4,
                n_val_rhythms=1, n_val_metric=1, n_test_random=1, n_test_metric=1, test_duration_ms=2000,
                replay_rounds=0, quiet=True, batch_size=32)
    return exp.config_for("quick", **{**base, **kw})


@pytest.mark.parametrize("validation", ["strict", "critic", "robust"])
def test_validation_curves(tmp_path: Path, validation: str) -> None:
    results = exp.run(_tiny(tmp_path, validation=validation))
    curve = results["curves"]["theta1"][1]
    assert len(curve) == 2  # steps 4 and 8
    if validation != "critic":  # cosines of the networks playing 2 validation rhythms
        assert all(0.0 <= v <= 1.0 for v in curve)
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
    robust = exp.strict_val_score(rhythms, cfg.task, plants)(nets)  # type: ignore[arg-type]
    assert robust == pytest.approx([sum(scripted) / 3])
    assert exp.strict_val_score(rhythms, cfg.task)(nets) == pytest.approx([scripted[0]])  # type: ignore[arg-type]


def test_bad_validation_choice(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="validation"):
        exp.run(_tiny(tmp_path, validation="nope"))
