from pathlib import Path

import pytest
import torch
from torch import nn

import cntrain
from cntrain.core.critic import CriticError
from cntrain.core.trainer import CollaborativeTrainer, lr_at


def target(x: torch.Tensor) -> torch.Tensor:
    return torch.sin(3 * x)


def critic(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # x: [B, 1], y: [N, B, 1]
    return -(y - target(x)).abs().sum(-1)


def sampler(b: int, g: torch.Generator) -> torch.Tensor:
    return torch.rand(b, 1, generator=g) * 2 - 1


X_VAL = torch.linspace(-1, 1, 257).unsqueeze(1)


def make(**kw) -> cntrain.CollaborativeTrainer:
    args = dict(
        model=lambda: cntrain.mlp(1, [32, 32], 1),
        critic=critic,
        n_networks=3,
        lr=3e-3,
        batch_size=64,
        seed=0,
        quiet=True,
    )
    args.update(kw)
    return cntrain.CollaborativeTrainer(**args)


def mae(net: nn.Module) -> float:
    with torch.no_grad():
        return float((net(X_VAL) - target(X_VAL)).abs().mean())


def test_learns_tiny_task() -> None:
    net0 = make().ensemble.network(0)
    start = mae(net0)
    result = make().fit(sampler, max_steps=1500, val_inputs=X_VAL, eval_every=250, patience=None)
    assert start > 0.3
    for net in result.networks:
        assert mae(net) < 0.08
    assert len(result.history.step) == 6 and result.history.samples[-1] == 1500 * 64
    assert result.stop_reason == "max_steps"


def test_same_seed_same_numbers_other_seed_differs() -> None:
    r1 = make().fit(sampler, max_steps=300, val_inputs=X_VAL, eval_every=100)
    r2 = make().fit(sampler, max_steps=300, val_inputs=X_VAL, eval_every=100)
    r3 = make(seed=1).fit(sampler, max_steps=300, val_inputs=X_VAL, eval_every=100)
    assert r1.history.val_score == r2.history.val_score
    assert r1.history.train_loss == r2.history.train_loss
    assert r1.history.val_score != r3.history.val_score


def _params(t: cntrain.CollaborativeTrainer) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in t.ensemble.params().items()}


@pytest.mark.parametrize(("data", "explore_sigma", "samples"),
                         [("sampler", 0.0, 1), ("dataset", 0.0, 1), ("dataset", 0.05, 1),
                          ("sampler", 0.05, 3)])
def test_resume_is_bit_identical(tmp_path: Path, data: str, explore_sigma: float, samples: int) -> None:
    """2000 steps straight == 1000 steps, save, new trainer, restore, 1000 more."""
    inputs = sampler if data == "sampler" else torch.rand(1000, 1) * 2 - 1
    kw = dict(lr_schedule="cosine", lr_final=1e-4, schedule_steps=2000, explore_sigma=explore_sigma,
              explore_samples=samples)
    fit = dict(val_inputs=X_VAL, eval_every=250, patience=None)
    straight = make(**kw)
    done = straight.fit(inputs, max_steps=2000, **fit)
    first = make(**kw)
    first.fit(inputs, max_steps=1000, **fit)
    first.save(tmp_path / "half.pt")
    second = make(**kw)
    second.restore(tmp_path / "half.pt")
    resumed = second.fit(inputs, max_steps=2000, **fit)
    for k, v in _params(straight).items():
        assert torch.equal(v, _params(second)[k]), k
    assert resumed.best_val == done.best_val
    assert resumed.history.val_score == done.history.val_score


def test_distance_is_a_setting_checked_on_restore(tmp_path: Path) -> None:
    fit = dict(val_inputs=X_VAL, eval_every=100, patience=None)
    l1, l2 = make(), make(distance="l2")
    a, b = l1.fit(sampler, max_steps=100, **fit), l2.fit(sampler, max_steps=100, **fit)
    assert a.history.train_loss != b.history.train_loss
    l2.save(tmp_path / "l2.pt")
    with pytest.raises(ValueError, match="distance"):
        make().restore(tmp_path / "l2.pt")
    with pytest.raises(ValueError, match="distance"):
        make(distance="huber")  # type: ignore[arg-type]


def test_explore_sigma_scores_perturbed_outputs_and_still_learns(tmp_path: Path) -> None:
    seen: dict[str, torch.Tensor] = {}

    def spy(name: str):  # records the outputs the critic is given on the first step
        def scored(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
            seen.setdefault(name, y.detach().clone())
            return critic(x, y)
        return scored

    fit = dict(val_inputs=X_VAL, eval_every=10, patience=None)
    make(critic=spy("plain")).fit(sampler, max_steps=1, **fit)
    noisy = make(critic=spy("noisy"), explore_sigma=0.05)
    noisy.fit(sampler, max_steps=1, **fit)
    noise = seen["noisy"] - seen["plain"]  # same init, same first batch: the difference is the noise
    assert noise.shape == (3, 64, 1) and 0.04 < noise.std().item() < 0.06
    result = make(explore_sigma=0.05).fit(sampler, max_steps=1500, val_inputs=X_VAL, eval_every=250,
                                          patience=None)
    assert all(mae(net) < 0.1 for net in result.networks)
    noisy.save(tmp_path / "noisy.pt")
    with pytest.raises(ValueError, match="explore_sigma"):
        make().restore(tmp_path / "noisy.pt")
    with pytest.raises(ValueError, match="explore_sigma"):
        make(explore_sigma=-1.0)


def test_explore_samples_keep_each_networks_best_draw_as_a_plain_loop_would() -> None:
    """K draws per network, one critic call [K * N, B, out]; per (network, sample) the
    best-scoring draw and its score, checked against a loop over draws."""
    calls: list[tuple[int, ...]] = []

    def spy(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        calls.append(tuple(y.shape))
        return critic(x, y)

    t = make(critic=spy, explore_sigma=0.5, explore_samples=4)
    x = sampler(64, torch.Generator().manual_seed(1))
    y = t.ensemble(x).detach()  # [3, 64, 1]
    state = t.gen.get_state()
    scored, scores = t._explore(x, y)
    assert calls == [(12, 64, 1)] and t.state.nonfinite_count == 0
    assert scored.shape == y.shape and scores.shape == (3, 64)
    t.gen.set_state(state)
    draws = y.unsqueeze(0) + 0.5 * torch.randn((4, 3, 64, 1), generator=t.gen)  # the same draws
    for n in range(3):
        for b in range(64):
            per_draw = [float(critic(x[b : b + 1], draws[k, n, b].view(1, 1, 1))) for k in range(4)]
            best = max(range(4), key=lambda k: per_draw[k])  # first of equals, as max(dim=0)
            assert torch.equal(scored[n, b], draws[best, n, b])
            assert scores[n, b].item() == pytest.approx(per_draw[best], abs=1e-6)


def test_one_explore_sample_is_the_plain_noise_and_more_still_learn(tmp_path: Path) -> None:
    fit = dict(val_inputs=X_VAL, eval_every=250, patience=None)
    one = make(explore_sigma=0.05).fit(sampler, max_steps=200, **fit)
    also_one = make(explore_sigma=0.05, explore_samples=1).fit(sampler, max_steps=200, **fit)
    assert one.history.train_loss == also_one.history.train_loss
    t = make(explore_sigma=0.05)  # one draw: the arithmetic of the noise before explore_samples
    x = sampler(64, torch.Generator().manual_seed(1))
    y = t.ensemble(x).detach()
    state = t.gen.get_state()
    scored, scores = t._explore(x, y)
    t.gen.set_state(state)
    assert torch.equal(scored, y + 0.05 * torch.randn(y.shape, generator=t.gen))
    assert torch.equal(scores, critic(x, scored))
    four = make(explore_sigma=0.05, explore_samples=4)
    result = four.fit(sampler, max_steps=1500, **fit)
    assert all(mae(net) < 0.1 for net in result.networks)
    four.save(tmp_path / "four.pt")
    with pytest.raises(ValueError, match="explore_samples"):
        make(explore_sigma=0.05).restore(tmp_path / "four.pt")
    with pytest.raises(ValueError, match="explore_samples"):
        make(explore_sigma=0.05, explore_samples=0)
    with pytest.raises(ValueError, match="explore_sigma"):
        make(explore_samples=2)  # draws without noise would all be equal


def test_val_score_replaces_the_critic_on_val_inputs() -> None:
    seen: list[int] = []

    def by_index(nets: list) -> list[float]:  # network i scores -i: network 0 is best
        seen.append(len(nets))
        return [-float(i) for i in range(len(nets))]

    result = make(val_score=by_index, selection="best").fit(sampler, max_steps=20, val_inputs=X_VAL,
                                                             eval_every=10, patience=None)
    assert seen == [3, 3] and result.history.val_score == [[0.0, -1.0, -2.0]] * 2
    assert result.chosen == 0
    with pytest.raises(ValueError, match="2 scores for 3 networks"):
        make(val_score=lambda nets: [0.0, 0.0]).fit(sampler, max_steps=10, val_inputs=X_VAL, eval_every=10)


def test_save_load_roundtrip(tmp_path: Path) -> None:
    t = make(selection="best")
    result = t.fit(sampler, max_steps=200, val_inputs=X_VAL, eval_every=100)
    t.save(tmp_path / "run.pt")
    net = cntrain.load(tmp_path / "run.pt")
    torch.testing.assert_close(net(X_VAL), result.network(X_VAL))
    assert result.chosen == max(range(3), key=lambda i: result.best_val[i])
    again = make(selection="best")
    again.restore(tmp_path / "run.pt")
    kept = again.kept()  # the kept networks of the restored run, without training
    assert kept.chosen == result.chosen and kept.steps == result.steps
    for a, b in zip(kept.networks, result.networks, strict=True):
        torch.testing.assert_close(a(X_VAL), b(X_VAL))


def test_checkpoint_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        cntrain.load(tmp_path / "nope.pt")
    t = make()
    t.fit(sampler, max_steps=10, val_inputs=X_VAL, eval_every=5)
    t.save(tmp_path / "ok.pt")
    data = (tmp_path / "ok.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated"):
        cntrain.load(tmp_path / "cut.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a cntrain"):
        cntrain.load(tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="other settings"):
        make(lr=1e-3).restore(tmp_path / "ok.pt")
    other = cntrain.CollaborativeTrainer(
        lambda: cntrain.mlp(1, [8], 1), critic, lr=3e-3, batch_size=64, quiet=True
    )
    with pytest.raises(ValueError, match="architecture"):
        other.restore(tmp_path / "ok.pt")
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temp files


def test_returns_best_validated_parameters() -> None:
    t = make(lr=3e-2)  # noisy: the last parameters are rarely the best ones
    r = t.fit(sampler, max_steps=600, val_inputs=X_VAL, eval_every=50, patience=None)
    for i, net in enumerate(r.networks):
        assert -mae(net) == pytest.approx(r.best_val[i], rel=1e-5)
        assert r.best_val[i] == max(row[i] for row in r.history.val_score)


def test_patience_stops_on_plateau() -> None:
    t = make(critic=lambda x, y: torch.zeros(y.shape[:2]))  # nothing can improve
    r = t.fit(sampler, max_steps=100_000, val_inputs=X_VAL, eval_every=10, patience=3)
    assert r.stop_reason == "patience" and r.steps == 40


def test_collapse_is_reported() -> None:
    state = {"calls": 0}

    def flipping(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        # honest critic for training and the first validations, then it turns on the networks
        state["calls"] += 1
        s = critic(x, y)
        return s if state["calls"] < 700 else s - 100.0

    t = make(critic=flipping)
    r = t.fit(sampler, max_steps=1000, val_inputs=X_VAL, eval_every=100, patience=None)
    assert r.collapses and {"step", "network", "best", "current"} <= set(r.collapses[0])


def test_nonfinite_worst_is_counted() -> None:
    def holes(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        s = critic(x, y)
        s[0, :2] = float("nan")
        return s

    r = make(critic=holes, nonfinite="worst").fit(sampler, max_steps=20, val_inputs=X_VAL[:4], eval_every=10)
    assert r.nonfinite_scores >= 40
    with pytest.raises(CriticError, match="non-finite"):
        make(critic=holes).fit(sampler, max_steps=20, val_inputs=X_VAL, eval_every=10)


def test_interrupt_saves_checkpoint(tmp_path: Path) -> None:
    calls = {"n": 0}

    def stops(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        calls["n"] += 1
        if calls["n"] == 30:
            raise KeyboardInterrupt
        return critic(x, y)

    t = make(critic=stops)
    r = t.fit(sampler, max_steps=1000, val_inputs=X_VAL, eval_every=10, checkpoint_path=tmp_path / "ck.pt")
    assert r.stop_reason == "interrupted"
    resumed = make()
    resumed.restore(tmp_path / "ck.pt")
    assert resumed.step == t.step > 0


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"n_networks": 1}, "n_networks"),
        ({"lr": 0.0}, "lr"),
        ({"batch_size": 0}, "batch_size"),
        ({"lr_schedule": "step"}, "lr_schedule"),
        ({"selection": "vote"}, "selection"),
        ({"nonfinite": "skip"}, "nonfinite"),
        ({"critic": 3}, "critic"),
    ],
)
def test_bad_config(kw: dict, msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        make(**kw)


def test_bad_fit_arguments_and_sampler() -> None:
    t = make()
    with pytest.raises(ValueError, match="max_steps"):
        t.fit(sampler, max_steps=0, val_inputs=X_VAL)
    with pytest.raises(ValueError, match="val_inputs"):
        t.fit(sampler, max_steps=10, val_inputs=torch.zeros(0, 1))
    with pytest.raises(ValueError, match="sampler must return"):
        t.fit(lambda b, g: torch.zeros(b + 1, 1), max_steps=10, val_inputs=X_VAL)
    with pytest.raises(ValueError, match="fewer than batch_size"):
        t.fit(torch.zeros(10, 1), max_steps=10, val_inputs=X_VAL)


def test_selection_modes() -> None:
    r = make(selection="ensemble").fit(sampler, max_steps=50, val_inputs=X_VAL, eval_every=25)
    assert isinstance(r.network, cntrain.EnsembleAverage)
    r1 = make(seed=5).fit(sampler, max_steps=20, val_inputs=X_VAL, eval_every=10)
    r2 = make(seed=5).fit(sampler, max_steps=20, val_inputs=X_VAL, eval_every=10)
    assert r1.chosen == r2.chosen and r1.network is r1.networks[r1.chosen]


def test_critic_gets_no_gradient_and_input_none() -> None:
    class ModuleCritic(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.w = nn.Parameter(torch.ones(1))

        def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
            return -(y * self.w - target(x)).abs().sum(-1)

    c = ModuleCritic()
    seen: list[bool] = []

    def sampler_spy(b: int, g: torch.Generator) -> torch.Tensor:
        x = sampler(b, g)
        seen.append(x.requires_grad)
        return x

    make(critic=c).fit(sampler_spy, max_steps=5, val_inputs=X_VAL, eval_every=5)
    assert c.w.grad is None and seen == [False] * 5


def test_lr_schedule() -> None:
    assert lr_at(0, 100, 1e-3, "constant", 0.0, 0) == 1e-3
    assert lr_at(0, 100, 1e-3, "cosine", 1e-5, 0) == pytest.approx(1e-3)
    assert lr_at(100, 100, 1e-3, "cosine", 1e-5, 0) == pytest.approx(1e-5)
    assert lr_at(50, 100, 1e-3, "cosine", 0.0, 0) == pytest.approx(5e-4)
    assert lr_at(4, 100, 1e-3, "constant", 0.0, 10) == pytest.approx(5e-4)


def test_tensorboard_logging(tmp_path: Path) -> None:
    make(log_dir=tmp_path / "tb").fit(sampler, max_steps=20, val_inputs=X_VAL, eval_every=10)
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))


def test_ctrl_c_stops_at_step_boundary_and_resumes_exactly(tmp_path: Path) -> None:
    import os
    import signal

    calls = {"n": 0}

    def signalling(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        calls["n"] += 1
        if calls["n"] == 57:  # a real SIGINT in the middle of a step
            os.kill(os.getpid(), signal.SIGINT)
        return critic(x, y)

    fit = dict(val_inputs=X_VAL, eval_every=50, patience=None)
    t = make(critic=signalling)
    r = t.fit(sampler, max_steps=200, checkpoint_path=tmp_path / "ck.pt", **fit)
    assert r.stop_reason == "interrupted" and 0 < t.step < 200
    resumed = make()
    resumed.restore(tmp_path / "ck.pt")
    resumed.fit(sampler, max_steps=200, **fit)
    straight = make()
    straight.fit(sampler, max_steps=200, **fit)
    for k, v in _params(straight).items():
        assert torch.equal(v, _params(resumed)[k]), k


def test_noise_after_a_tiny_gain_is_not_a_collapse() -> None:
    # validation scores wobble by 3% around -0.63 right from the start (as on Griewank)
    wobble = iter([0.0, 0.02, -0.015, -0.02, 0.01, -0.02, -0.02, 0.0, 0.0, 0.0] * 10)

    def noisy(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        s = torch.full(y.shape[:2], -0.63)
        return s + next(wobble) if len(x) == len(X_VAL) else s  # wobble on validation calls

    r = make(critic=noisy).fit(sampler, max_steps=200, val_inputs=X_VAL, eval_every=20, patience=None)
    assert r.collapses == []


def test_init_from_starts_from_saved_networks_with_fresh_state(tmp_path: Path) -> None:
    def make() -> CollaborativeTrainer:
        return CollaborativeTrainer(
            lambda: cntrain.mlp(1, [8], 1),
            lambda x, y: -(y - x).abs().sum(-1),
            seed=0,
            batch_size=16,
            quiet=True,
        )

    a = make()
    x_val = torch.rand(32, 1)
    a.fit(lambda b, g: torch.rand(b, 1, generator=g), max_steps=20, val_inputs=x_val, eval_every=10)
    a.save(tmp_path / "a.pt")
    b = CollaborativeTrainer(
        lambda: cntrain.mlp(1, [8], 1), lambda x, y: -(y - x).abs().sum(-1), seed=5, batch_size=16, quiet=True
    )
    b.init_from(tmp_path / "a.pt")
    assert b.step == 0 and not b.state.history.step
    for k, v in a.ensemble.state_dict().items():
        torch.testing.assert_close(b.ensemble.state_dict()[k], v)
    with pytest.raises(ValueError, match="no matching ensemble"):
        CollaborativeTrainer(lambda: cntrain.mlp(1, [9], 1), lambda x, y: -y.sum(-1)).init_from(
            tmp_path / "a.pt"
        )
    # kept=True: each network at its kept (best-validated) parameters, not the last ones
    a.state.best_params = {k: v + 0.5 for k, v in a.state.best_params.items()}  # make them differ
    a.save(tmp_path / "a2.pt")
    c = make()
    c.init_from(tmp_path / "a2.pt", kept=True)
    for k, v in a.state.best_params.items():
        torch.testing.assert_close(c.ensemble.stacked_state()[k], v)
    assert c.step == 0


def test_nan_on_some_validation_inputs_still_keeps_trained_networks() -> None:
    import math

    def holes(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # NaN wherever x > 0.95 (issue 28)
        s = critic(x, y)
        return s.masked_fill((x[:, 0] > 0.95).expand_as(s), float("nan"))

    t = make(critic=holes, nonfinite="worst")
    start = mae(t.ensemble.network(0))
    r = t.fit(sampler, max_steps=600, val_inputs=X_VAL, eval_every=100, patience=3)
    assert all(math.isfinite(v) for row in r.history.val_score for v in row)
    assert mae(r.network) < start / 2 and r.steps == 600
    per_eval = int((X_VAL > 0.95).sum()) * 3  # validation's NaN scores are counted too
    assert r.nonfinite_scores > per_eval * len(r.history.step)


def test_a_network_is_kept_from_the_first_evaluation_even_at_minus_inf() -> None:
    t = make(val_score=lambda nets: [float("nan"), float("-inf"), float("-inf")])
    initial = {k: v.clone() for k, v in t.ensemble.network(0).state_dict().items()}
    r = t.fit(sampler, max_steps=10, val_inputs=X_VAL, eval_every=5, patience=None)
    assert r.history.step == [5, 10]
    kept = r.networks[0].state_dict()  # before issue 28: the initial weights (never kept at -inf)
    assert kept.keys() == initial.keys() and not all(torch.equal(kept[k], initial[k]) for k in kept)
