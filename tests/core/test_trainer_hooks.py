"""The trainer's user-facing hooks: on_eval callbacks, logging, train_step, input and extra checks."""

import logging
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

import cntrain
from cntrain._extras import MissingExtraError
from cntrain.core.critic import call_critic_deferred

from .test_trainer import X_VAL, critic, make, sampler


def test_on_eval_sees_every_evaluation_and_can_stop_early() -> None:
    seen: list[tuple[int, list[float], int]] = []

    def record(step: int, scores: list[float], networks: list[nn.Module]) -> None:
        seen.append((step, scores, len(networks)))

    t = make()
    r = t.fit(sampler, max_steps=100, val_inputs=X_VAL, eval_every=25, patience=None, on_eval=record)
    assert [s for s, _, _ in seen] == [25, 50, 75, 100] and r.stop_reason == "max_steps"
    assert [sc for _, sc, _ in seen] == r.history.val_score and {n for _, _, n in seen} == {3}

    # early stopping of one's own: stop once the best network is within 0.2 of the target
    def good_enough(step: int, scores: list[float], networks: list[nn.Module]) -> bool:
        return max(scores) > -0.2

    r = make().fit(sampler, max_steps=5000, val_inputs=X_VAL, eval_every=50, patience=None,
                   on_eval=good_enough)
    assert r.stop_reason == "callback" and r.steps < 5000 and r.steps % 50 == 0
    assert max(r.history.val_score[-1]) > -0.2 and max(r.history.val_score[-2]) <= -0.2


def test_on_eval_networks_are_the_current_parameters_as_copies() -> None:
    copies: list[list[nn.Module]] = []
    t = make()
    t.fit(sampler, max_steps=20, val_inputs=X_VAL, eval_every=20,
          on_eval=lambda step, scores, nets: copies.append(nets) and None)
    (nets,) = copies
    for i, net in enumerate(nets):
        with torch.no_grad():
            torch.testing.assert_close(net(X_VAL), t.ensemble(X_VAL)[i])
    before = t.ensemble.snapshot()
    with torch.no_grad():  # changing a copy leaves the trainer's networks alone
        next(nets[0].parameters()).add_(1.0)
    assert all(torch.equal(v, before[k]) for k, v in t.ensemble.stacked_state().items())
    with pytest.raises(ValueError, match="on_eval must be callable"):
        t.fit(sampler, max_steps=40, val_inputs=X_VAL, on_eval=3)  # type: ignore[arg-type]


def test_collapse_notice_goes_through_logging(caplog: pytest.LogCaptureFixture,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    state = {"calls": 0}

    def flipping(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        state["calls"] += 1
        s = critic(x, y)
        return s if state["calls"] < 700 else s - 100.0

    with caplog.at_level(logging.WARNING, logger="cntrain"):
        r = make(critic=flipping).fit(sampler, max_steps=1000, val_inputs=X_VAL, eval_every=100,
                                      patience=None)
    notices = [rec for rec in caplog.records if rec.name == "cntrain" and "collapsed" in rec.message]
    assert len(notices) == len(r.collapses) >= 1
    assert f"network {int(r.collapses[0]['network'])} collapsed at step" in notices[0].message
    assert all(rec.levelno == logging.WARNING for rec in notices)
    assert "collapsed" not in capsys.readouterr().out  # not printed on stdout


def test_train_step_is_the_step_fit_runs() -> None:
    by_fit = make()
    by_fit.fit(sampler, max_steps=30, val_inputs=X_VAL, eval_every=30)
    by_hand = make()
    for _ in range(30):
        losses = by_hand.train_step(sampler(64, by_hand.gen))
    assert losses.shape == (3,) and not losses.requires_grad and by_hand.step == 30
    for k, v in by_fit.ensemble.params().items():
        assert torch.equal(v, by_hand.ensemble.params()[k]), k
    with pytest.raises(ValueError, match="needs max_steps"):
        make(lr_schedule="cosine").train_step(sampler(64, torch.Generator()))


def test_float64_sampler_with_float32_networks_names_the_sampler_and_the_fix() -> None:
    def sample64(b: int, g: torch.Generator) -> torch.Tensor:
        return sampler(b, g).double()

    with pytest.raises(ValueError, match=r"sampler 'sample64' gives torch.float64 inputs but the "
                                         r"networks are torch.float32.*x.to\(torch.float32\)"):
        make().fit(sample64, max_steps=10, val_inputs=X_VAL)
    with pytest.raises(ValueError, match="val_inputs gives torch.float64"):
        make().fit(sampler, max_steps=10, val_inputs=X_VAL.double())
    with pytest.raises(ValueError, match="training dataset gives torch.float64"):
        make().fit(torch.rand(100, 1, dtype=torch.float64), max_steps=10, val_inputs=X_VAL)
    # the fix the message gives: float64 networks
    t = make(model=lambda: cntrain.mlp(1, [8], 1).to(torch.float64))
    r = t.fit(sample64, max_steps=10, val_inputs=X_VAL.double(), eval_every=10)
    assert r.steps == 10 and next(r.network.parameters()).dtype == torch.float64


def test_non_finite_sampler_inputs_name_the_sampler() -> None:
    def holes(b: int, g: torch.Generator) -> torch.Tensor:
        x = sampler(b, g)
        x[3] = float("nan")
        return x

    with pytest.raises(ValueError, match="sampler 'holes' returned non-finite inputs"):
        make().fit(holes, max_steps=10, val_inputs=X_VAL)
    with pytest.raises(ValueError, match="non-float"):
        make().fit(lambda b, g: torch.zeros(b, 1, dtype=torch.long), max_steps=10, val_inputs=X_VAL)


def test_deferred_critic_check_masks_and_counts_on_the_device() -> None:
    def holes(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        s = critic(x, y)
        s[1, :5] = float("inf")
        return s

    scores, n_bad = call_critic_deferred(holes, X_VAL[:8], torch.zeros(3, 8, 1))
    assert isinstance(n_bad, torch.Tensor) and int(n_bad) == 5
    assert torch.isneginf(scores[1, :5]).all() and torch.isfinite(scores[:, 5:]).all()


def test_log_dir_without_tensorboard_stops_at_construction(monkeypatch: pytest.MonkeyPatch,
                                                           tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # as if not installed
    monkeypatch.delitem(sys.modules, "torch.utils.tensorboard", raising=False)
    with pytest.raises(MissingExtraError) as e:
        make(log_dir=tmp_path / "tb")
    assert str(e.value) == ("CollaborativeTrainer(log_dir=...) needs tensorboard: "
                            "pip install 'cntrain[tensorboard]'")
    assert isinstance(e.value, ImportError) and not (tmp_path / "tb").exists()
    make()  # without log_dir nothing needs it
