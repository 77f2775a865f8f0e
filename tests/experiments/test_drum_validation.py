"""Validation and selection of the drum experiment: the strict closed-loop cosine decides each
network's kept parameters, and ``--selection`` which network (or the ensemble) is deployed."""

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from cntrain.baselines.stroke import StrokeController
from cntrain.experiments import drum as exp
from cntrain.experiments.drum_report import PICK
from cntrain.tasks import drum

CFG = exp.DRUM


def _tiny(tmp_path: Path, **kw: object) -> exp.DrumExperimentConfig:
    (tmp_path / "perf.txt").write_text("300\n700\n1100\n")
    base = dict(out=tmp_path / "run", hidden=(8,), max_steps=8, eval_every=4, n_train_rhythms=4, n_val=1,
                n_test=1, test_duration_ms=2000, replay_rounds=0, quiet=True, batch_size=32,
                rhythm_file=tmp_path / "perf.txt")
    return exp.config_for("quick", **{**base, **kw})


class _AsModule(torch.nn.Module):
    """A policy function as a module (networks are played side by side as modules)."""

    def __init__(self, policy: Callable[[torch.Tensor], torch.Tensor]) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.policy(x)


def _silent(x: torch.Tensor) -> torch.Tensor:
    return torch.zeros(x.shape[0], CFG.n_commands)


def test_strict_validation_is_the_mean_strict_cosine_of_each_network_playing_the_rhythms() -> None:
    rhythms = (exp.material.random_rhythms(1, CFG, seed=2000)[0] + exp.material.metric_patterns(1, CFG, 2001))
    scripted = StrokeController(CFG)
    expected = []
    for r in rhythms:  # one rhythm at a time, played by hand
        played = drum.play(scripted, exp.material.to_grid([r], r.duration_ms), CFG)
        expected.append(drum.strict_cosine(r.onsets_ms, played.onset_times(0), r.duration_ms))
    score = exp.strict_val_score(rhythms)([_AsModule(scripted), _AsModule(_silent)])
    assert score == pytest.approx([float(np.mean(expected)), 0.0])  # silent: misses every target
    assert score[0] > 0.99  # the model-based controller on its own model


def test_the_trainer_validates_on_the_runs_own_validation_rhythms(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[list[exp.material.Rhythm]] = []

    def recording(rhythms: list[exp.material.Rhythm]) -> Callable[[Any], list[float]]:
        seen.append(rhythms)
        return lambda networks: [0.5, 0.25, 0.125]

    monkeypatch.setattr(exp, "strict_val_score", recording)
    trainer = exp.make_trainer(_tiny(tmp_path, n_val=2, seed=3), torch.zeros(64, 32))
    assert trainer.validate(torch.zeros(1, 32)) == [0.5, 0.25, 0.125]  # val_score, not the critic
    # seed 3: random rhythms of seed 2003 (derive_seed(3, "drum_val")), metric patterns of 2004
    expected = exp.material.random_rhythms(2, CFG, seed=2003)[0] + exp.material.metric_patterns(2, CFG, 2004)
    assert len(seen) == 1 and len(seen[0]) == 4
    assert all(np.array_equal(a.onsets_ms, b.onsets_ms) for a, b in zip(seen[0], expected, strict=True))


def _fixed_scores(scores: list[float]) -> Callable[[Any], Callable[[Any], list[float]]]:
    """A stand-in for :func:`exp.strict_val_score` whose validations always give ``scores``."""
    return lambda rhythms: lambda networks: list(scores)


@pytest.mark.parametrize("selection, seed, chosen", [("random", 0, "theta3"), ("random", 1, "theta2"),
                                                     ("best", 0, "theta2"), ("ensemble", 0, "ensemble")])
def test_selection_picks_the_deployed_network(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              selection: str, seed: int, chosen: str) -> None:
    # every validation scores the three networks 0.1, 0.3, 0.2: best keeps theta2; random is the
    # paper's seeded pick (seed 0: theta3, seed 1: theta2); ensemble deploys the output average
    monkeypatch.setattr(exp, "strict_val_score", _fixed_scores([0.1, 0.3, 0.2]))
    cfg = _tiny(tmp_path, selection=selection, seed=seed, max_steps=4)
    results = exp.run(cfg)
    assert results["chosen"] == chosen
    extra = {"ensemble"} if selection == "ensemble" else set()
    assert set(results["rows"]) == {"theta1", "theta2", "theta3", "scripted", "phi"} | extra
    table = (tmp_path / "run" / "table.md").read_text()
    assert f"): {chosen}." in table and PICK[selection] in table
    if selection == "ensemble":  # the row is the output average of the three kept networks
        trainer = exp.make_trainer(cfg, torch.zeros(64, 32))
        trainer.restore(tmp_path / "run" / "checkpoints" / "cnt.pt")
        ens = trainer.kept().network
        sim_set = drum.held_out_rhythms(1, 1, 2000, CFG)
        cos, _ = drum.sim_cosines([ens], sim_set, CFG)
        assert results["rows"]["ensemble"]["sim"] == pytest.approx(float(np.mean(cos[0])))
        assert "ensemble (CNT, output average)" in table
