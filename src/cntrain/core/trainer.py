"""The collaborative trainer (paper Section 3).

One training step, top to bottom (see :meth:`CollaborativeTrainer.train_step`):

1. draw a batch ``x: [B, in]`` (sampler or fixed dataset, seeded generator);
2. run the N networks on it: ``y: [N, B, out]``;
3. score every output with the critic under ``no_grad``: ``scores: [N, B]``;
4. per-network ranking losses (Eq. 1-3), summed, one backward (targets are
   detached, so each network only gets gradient from its own loss);
5. one Adam step with the same learning rate for every network.

Every ``eval_every`` steps the networks are scored on a fixed validation set
(mean critic score per network).  Training stops when the mean of those scores
across networks has not improved for ``patience`` evaluations (the paper's rule),
or at ``max_steps`` / ``max_time_s``.  Each network's best-validated parameters
are kept and returned.  After every evaluation ``fit``'s ``on_eval(step, scores,
networks)`` callback (logging to W&B or MLflow, a stopping rule of your own) may end the
run.  Collapse notices go to the ``"cntrain"`` logger (:mod:`logging`, level WARNING).
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from .._extras import require_extra
from .checkpoint import CheckpointError, check_plain, read_training_state, write_checkpoint
from .checks import StepChecks, trainer_args, writable_checkpoint
from .critic import NonFinite, call_critic
from .ensemble import Backend, EnsembleAverage, StackedEnsemble
from .ranking import Distance, cnt_losses
from .schedule import LRSchedule, Schedule, lr_at
from .state import FitResult, History, TrainState

__all__ = ["CollaborativeTrainer", "FitResult", "History", "LRSchedule", "OnEval", "Sampler", "Schedule",
           "TrainState", "lr_at"]

log = logging.getLogger("cntrain")

Sampler = Callable[[int, torch.Generator], Tensor]
"""``sample(batch_size, generator) -> x: [B, in]``, drawn with the generator only (seeded)."""
OnEval = Callable[[int, list[float], list[nn.Module]], "bool | None"]
"""``on_eval(step, scores [N], networks) -> stop?``: called by ``fit`` after every evaluation."""
Selection = Literal["random", "best", "ensemble"]


class CollaborativeTrainer:
    """Train ``n_networks`` copies of ``model()`` from a critic's scores (CNT).

    Args:
        model: factory called once per network (each call a fresh random init).
        critic: ``critic(x: [B, in], y: [N, B, out]) -> scores [N, B]``, higher is better.
        n_networks: N >= 2 (paper: 3).
        lr: Adam learning rate, shared by all networks (paper).
        batch_size: inputs per step.
        seed: seeds initialisation, batches and the random choice of network.
        backend: how the stack runs: auto | fused | vmap | loop.
        lr_schedule: constant (paper) or cosine (decay to ``lr_final``), or a function
            ``lr(step) -> float`` of the 0-based step (then ``lr``, ``lr_final`` and the warm-up
            only bound and document it; checkpoints record it as ``"custom"``).
        lr_final: final learning rate of the cosine schedule.
        warmup_steps: linear warm-up steps (0 = none).
        schedule_steps: length of the cosine schedule; None = the ``max_steps`` of ``fit``.
        nonfinite: "raise" on NaN/inf scores, or "worst" to rank them last.
        selection: network kept for inference: random (paper), best (validation) or
            ensemble (output average of all N; the paper's future work).
        collapse_fraction: a network whose validation score falls below its best by
            more than this fraction of ``max(gain, |best|)`` (gain: first evaluation
            -> best) on two evaluations in a row is reported as collapsed (logged and
            listed in the result).
        log_dir: TensorBoard folder (None = no TensorBoard; needs ``pip install 'cntrain[tensorboard]'``).
        task: plain data saved with every checkpoint under ``"task"`` (e.g. what rebuilds
            an IK task's kinematic chain), never used in training.
        quiet: no progress bar.
        device: torch device for networks and inputs.
        distance: l1 (Eq. 1, paper) or l2 (squared differences, beyond the paper).
        val_score: ``val_score(networks) -> [N]`` scores the networks themselves (e.g.
            closed-loop play) at every evaluation, instead of the mean critic score on
            ``val_inputs``; it decides each network's kept parameters and the curves.
        explore_sigma: beyond the paper, 0 = off (the paper): the critic scores every
            output plus Gaussian noise of this standard deviation (output units; seeded by
            ``seed``), and Eq. 2-3 build their targets from those scored outputs, so the
            ranking still compares distinct outputs once the networks agree.
        explore_samples: beyond the paper, with ``explore_sigma > 0``: each network's output
            gets this many independent noise draws, the critic scores all of them in one call
            (``y: [K * N, B, out]``, so a critic must not assume N rows), and the
            best-scoring draw stands for the network in Eq. 1-3 (a one-step local search
            around every network; 1 = one draw, the plain noise).
    """

    def __init__(
        self, model: Callable[[], nn.Module], critic: Callable[[Tensor, Tensor], Tensor],
        n_networks: int = 3, lr: float = 1e-3, batch_size: int = 256, seed: int = 0,
        backend: Backend = "auto", lr_schedule: LRSchedule = "constant",
        lr_final: float = 0.0,
        warmup_steps: int = 0, schedule_steps: int | None = None, nonfinite: NonFinite = "raise",
        selection: Selection = "random", collapse_fraction: float = 0.5,
        log_dir: str | Path | None = None, quiet: bool = False,
        device: str | torch.device = "cpu", task: dict[str, Any] | None = None,
        distance: Distance = "l1",
        val_score: Callable[[list[nn.Module]], Sequence[float]] | None = None,
        explore_sigma: float = 0.0, explore_samples: int = 1,
    ) -> None:
        dev = trainer_args(critic=critic, n_networks=n_networks, lr=lr, batch_size=batch_size,
                           lr_schedule=lr_schedule, lr_final=lr_final, warmup_steps=warmup_steps,
                           schedule_steps=schedule_steps, nonfinite=nonfinite, selection=selection,
                           distance=distance, explore_sigma=explore_sigma, explore_samples=explore_samples,
                           seed=seed, collapse_fraction=collapse_fraction, device=device)
        if log_dir is not None:  # fail before training, not at its first evaluation
            require_extra("torch.utils.tensorboard", "tensorboard", "CollaborativeTrainer(log_dir=...)")
        self.critic, self.n, self.lr, self.batch_size = critic, n_networks, lr, batch_size
        self.seed = int(seed)
        self.lr_schedule, self.lr_final, self.warmup = lr_schedule, lr_final, warmup_steps
        self.schedule_steps = schedule_steps
        self.nonfinite, self.selection, self.collapse_fraction = nonfinite, selection, collapse_fraction
        self.distance, self.val_score, self.explore_sigma = distance, val_score, explore_sigma
        self.explore_samples = explore_samples
        self.log_dir, self.quiet, self.device = log_dir, quiet, dev
        self.task = task
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.ensemble = StackedEnsemble(model, n_networks, backend).to(self.device)
        try:
            self.opt = torch.optim.Adam(self.ensemble.parameters(), lr=lr, fused=True)
        except (RuntimeError, TypeError):  # fused Adam unavailable for this device/dtype
            self.opt = torch.optim.Adam(self.ensemble.parameters(), lr=lr, foreach=True)
        self.gen = torch.Generator().manual_seed(seed)
        self.state = TrainState.initial(n_networks, self.ensemble.snapshot())
        self.result: FitResult | None = None
        self.checks = StepChecks(critic, nonfinite, next(iter(self.ensemble.parameters())).dtype)

    @property
    def step(self) -> int:
        """Training steps taken so far (restored runs included)."""
        return self.state.step

    # -- inputs ------------------------------------------------------------------
    def _batch(self, source: Sampler | Tensor) -> Tensor:
        if isinstance(source, Tensor):  # fixed dataset: epochs of seeded permutations
            st = self.state
            if st.data_perm is None or st.data_pos + self.batch_size > len(st.data_perm):
                st.data_perm, st.data_pos = torch.randperm(len(source), generator=self.gen), 0
            idx = st.data_perm[st.data_pos : st.data_pos + self.batch_size]
            st.data_pos += self.batch_size
            return source[idx].to(self.device)
        x = source(self.batch_size, self.gen)
        self.checks.sampled(x, source, self.batch_size)
        return x.to(self.device)

    def _scores(self, x: Tensor, y: Tensor) -> Tensor:
        """Critic scores ``[N', B]`` of outputs ``y: [N', B, out]`` for a training step."""
        scores, n_bad = self.checks.scores(x, y)
        self.state.nonfinite_count += n_bad
        return scores

    # -- one step ----------------------------------------------------------------
    def train_step(self, x: Tensor, max_steps: int | None = None) -> Tensor:
        """One CNT step on the batch ``x: [B, in]`` (on the trainer's device and dtype): forward,
        critic, Eq. 1-3 losses, one backward and one Adam step; ``fit`` runs exactly this.

        ``max_steps``: the run's length for the cosine schedule (``schedule_steps`` wins where set).
        Returns the N losses ``[N]`` (detached, on the device)."""
        st = self.state
        self.checks.dtype_of(x, "the batch")
        total = self.schedule_steps or max_steps
        if total is None and self.lr_schedule == "cosine":
            raise ValueError("train_step needs max_steps (or schedule_steps) for the cosine schedule")
        lr = lr_at(st.step, total or st.step + 1, self.lr, self.lr_schedule, self.lr_final, self.warmup)
        for group in self.opt.param_groups:
            group["lr"] = lr
        y = self.ensemble(x)  # [N, B, out]
        if self.explore_sigma:  # scored: [N, B, out], what stands for each network in Eq. 1-3
            scored, scores = self._explore(x, y.detach())
        else:
            scored, scores = None, self._scores(x, y)  # [N, B]
        losses = cnt_losses(y.flatten(2), scores, self.distance,
                            None if scored is None else scored.flatten(2))  # [N]
        self.opt.zero_grad(set_to_none=True)
        losses.sum().backward()
        self.opt.step()
        losses = losses.detach()
        if st.loss_sum.device != losses.device:
            st.loss_sum = st.loss_sum.to(losses.device)
        st.loss_sum += losses
        st.loss_count += 1
        st.step += 1
        return losses

    def _explore(self, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """``y: [N, B, out]`` -> ``(scored [N, B, out], scores [N, B])``:
        K = ``explore_samples`` noisy draws per network, all scored in one critic call as
        ``[K * N, B, out]``, and per (network, sample) the best draw kept."""
        k, n = self.explore_samples, self.n
        noise = torch.randn((k, *y.shape), generator=self.gen, dtype=y.dtype).to(y.device)
        draws = y.unsqueeze(0) + self.explore_sigma * noise  # [K, N, B, out]
        flat = self._scores(x, draws.flatten(0, 1))  # [K * N, B]
        all_scores = flat.view(k, n, -1)  # [K, N, B]
        scores, best = all_scores.max(dim=0)  # [N, B]; ties: the first draw
        index = best.view(1, n, -1, *([1] * (y.dim() - 2))).expand(1, *y.shape)
        return torch.gather(draws, 0, index)[0], scores

    # -- validation ----------------------------------------------------------------
    @torch.no_grad()
    def validate(self, val_inputs: Tensor, chunk: int = 8192) -> list[float]:
        """Mean critic score per network on ``val_inputs: [M, in]`` -> ``[N]``, or
        ``val_score(networks)`` when the trainer was given one."""
        if self.val_score is not None:
            scores = [float(v) for v in self.val_score(self.ensemble.networks())]
            if len(scores) != self.n:
                raise ValueError(f"val_score returned {len(scores)} scores for {self.n} networks")
            return scores
        chunks = []  # [N, b] each; under nonfinite="worst" a NaN/inf one counts as the worst finite
        for start in range(0, len(val_inputs), chunk):
            xb = val_inputs[start : start + chunk].to(self.device)
            chunks.append(call_critic(self.critic, xb, self.ensemble(xb), self.nonfinite)[0].double())
        return self.checks.val_means(chunks, len(val_inputs))

    def _evaluate(self, val_inputs: Tensor, writer: Any) -> None:
        st = self.state
        scores = self.validate(val_inputs)
        st.nonfinite_count += self.checks.flush()  # training's and this validation's
        for event in st.record(scores, self.ensemble.stacked_state(), self.collapse_fraction):
            log.warning("network %d collapsed at step %d: validation score %.4g vs best %.4g",
                        int(event["network"]), st.step, event["current"], event["best"])
        mean = sum(scores) / len(scores)
        train = (st.loss_sum / max(1, st.loss_count)).tolist()
        st.loss_sum, st.loss_count = torch.zeros_like(st.loss_sum), 0
        lr = self.opt.param_groups[0]["lr"]
        st.history.append(st.step, st.step * self.batch_size, train, list(scores), lr, st.wall_s)
        if writer is not None:
            for i in range(self.n):
                writer.add_scalar(f"train/loss_{i}", train[i], st.step)
                writer.add_scalar(f"eval/score_{i}", scores[i], st.step)
            writer.add_scalar("eval/mean_score", mean, st.step)
            writer.add_scalar("train/lr", lr, st.step)
            writer.add_scalar("train/nonfinite_scores", st.nonfinite_count, st.step)

    # -- the loop --------------------------------------------------------------------
    def fit(
        self, inputs: Sampler | Tensor, max_steps: int, val_inputs: Tensor, eval_every: int = 250,
        patience: int | None = 10, max_time_s: float | None = None,
        checkpoint_path: str | Path | None = None, checkpoint_every: int | None = None,
        on_eval: OnEval | None = None,
    ) -> FitResult:
        """Train until ``max_steps`` (counted from step 0, so a restored trainer
        continues), ``patience`` evaluations without improvement of the mean
        validation score (None = never), ``max_time_s`` seconds of this call, or
        until ``on_eval`` asks to stop.

        ``inputs``: a sampler ``sample(batch_size, generator) -> [B, in]`` or a
        fixed dataset ``[M, in]``.  ``val_inputs: [M_val, in]``.

        ``on_eval(step, scores, networks)`` is called after every evaluation with the
        step count, the N validation scores just measured and the N networks at their
        current parameters (independent copies in eval mode); returning ``True`` stops
        training (``stop_reason="callback"``; the kept parameters are returned as usual).
        Use it to log to W&B or MLflow, or for a stopping rule of your own::

            def log(step, scores, networks):
                wandb.log({"step": step, "best_score": max(scores)})
                return max(scores) > -0.01  # good enough: stop

            trainer.fit(sample, max_steps=10_000, val_inputs=x_val, on_eval=log)
        """
        self.checks.fit_args(inputs, max_steps, val_inputs, eval_every, patience, self.batch_size, on_eval)
        if checkpoint_path is not None:
            writable_checkpoint(checkpoint_path)
        # a restored run that had already stopped on the plateau takes no more steps
        stop = "patience" if patience is not None and self.state.bad_evals >= patience else "max_steps"
        first = self._batch(inputs) if self.state.step < max_steps and stop != "patience" else None
        if first is not None:  # the first step's batch, checked before any step
            self.checks.first_batch(first, inputs, val_inputs, self.ensemble)
        writer = None
        if self.log_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(self.log_dir), purge_step=self.state.step)
        bar = tqdm(total=max_steps, initial=self.state.step, disable=self.quiet or not sys.stderr.isatty(),
                   desc="cntrain", unit="step", dynamic_ncols=True)
        t0, wall0 = time.perf_counter(), self.state.wall_s
        # Ctrl-C stops at the next step boundary, so the saved state resumes exactly;
        # a second Ctrl-C interrupts at once.
        sigint: list[bool] = []

        def on_sigint(signum: int, frame: object) -> None:
            if sigint:
                raise KeyboardInterrupt
            sigint.append(True)

        main_thread = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, on_sigint) if main_thread else None
        try:
            while self.state.step < max_steps and stop != "patience":
                x, first = (self._batch(inputs) if first is None else first), None
                self.train_step(x, self.schedule_steps or max_steps)
                self.state.wall_s = wall0 + time.perf_counter() - t0
                bar.update(1)
                if self.state.step % eval_every == 0 or self.state.step == max_steps:
                    self._evaluate(val_inputs, writer)
                    bar.set_postfix(val=f"{sum(self.state.history.val_score[-1]) / self.n:.4g}")
                    if patience is not None and self.state.bad_evals >= patience:
                        stop = "patience"
                    if self._call_back(on_eval):
                        stop = "callback"
                if checkpoint_path and checkpoint_every and self.state.step % checkpoint_every == 0:
                    self.save(checkpoint_path)
                if stop in ("patience", "callback"):
                    break
                if sigint:  # Ctrl-C: after this step's evaluation and checkpoint, before the next step
                    stop = "interrupted"
                    break
                if max_time_s is not None and time.perf_counter() - t0 >= max_time_s:
                    stop = "max_time"
                    break
            if stop != "interrupted" and self.state.history.step[-1:] != [self.state.step]:
                self._evaluate(val_inputs, writer)  # the last parameters are validated too (not on Ctrl-C)
                self._call_back(on_eval)  # training ends anyway
        except KeyboardInterrupt:
            stop = "interrupted"
        finally:
            bar.close()
            if main_thread:
                signal.signal(signal.SIGINT, previous)
            if writer is not None:
                writer.close()
        self.result = self._result(stop)
        if checkpoint_path is not None:
            self.save(checkpoint_path)
        return self.result

    def _call_back(self, on_eval: OnEval | None) -> bool:
        """Run ``on_eval`` on the evaluation just recorded; True: it asks to stop."""
        if on_eval is None:
            return False
        st = self.state
        return bool(on_eval(st.step, list(st.history.val_score[-1]), self.ensemble.networks()))

    def _result(self, stop: str) -> FitResult:
        networks = [self.ensemble.network(i, self.state.best_params) for i in range(self.n)]
        if self.selection == "random":  # paper: one network at random (seeded)
            chosen = int(torch.randint(self.n, (1,), generator=torch.Generator().manual_seed(self.seed)))
        else:
            chosen = max(range(self.n), key=lambda i: self.state.best_val[i])
        network = EnsembleAverage(networks).eval() if self.selection == "ensemble" else networks[chosen]
        return FitResult(
            networks=networks, chosen=chosen, network=network, history=self.state.history,
            best_val=list(self.state.best_val), stop_reason=stop, steps=self.state.step,
            samples_seen=self.state.step * self.batch_size, wall_s=self.state.wall_s,
            collapses=list(self.state.collapses), nonfinite_scores=self.state.nonfinite_count,
        )

    def kept(self) -> FitResult:
        """The networks as kept so far (each at its best validation score) without
        training, e.g. after :meth:`restore`: the result the last ``fit`` returned, or
        one built from the restored state."""
        return self.result or self._result("restored")

    # -- checkpoints -------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        """The trainer's settings as plain data (checkpoints store them; :meth:`restore` compares)."""
        return {"n_networks": self.n, "lr": self.lr, "batch_size": self.batch_size, "seed": self.seed,
                "backend": self.ensemble.backend,
                "lr_schedule": "custom" if callable(self.lr_schedule) else self.lr_schedule,
                "lr_final": self.lr_final, "warmup_steps": self.warmup,
                "schedule_steps": self.schedule_steps, "nonfinite": self.nonfinite,
                "selection": self.selection, "collapse_fraction": self.collapse_fraction,
                "distance": self.distance, "explore_sigma": self.explore_sigma,
                "explore_samples": self.explore_samples}

    def save(self, path: str | Path) -> None:
        """Write the whole training state atomically (resumable with :meth:`restore`) as a data-only
        checkpoint; ``task`` must then be plain data (dicts, lists, strings, numbers)."""
        check_plain(self.task, "CollaborativeTrainer(task=...) (saved in every checkpoint)")
        self.state.nonfinite_count += self.checks.flush()
        result = self.result or self._result("checkpoint")
        write_checkpoint(path, {
            "kind": self._kind(), "holds": "trainer", "config": self.config(),
            "ensemble": self.ensemble.state_dict(),
            "rng": {"data": self.gen.get_state(), "torch": torch.get_rng_state()},
            "state": self.state.to_dict(), "inference": result.network, "chosen": result.chosen,
            "task": self.task,
        }, raw={"optimizer": self.opt.state_dict()})

    def _kind(self) -> str | None:
        kind = self.task.get("kind") if isinstance(self.task, dict) else None
        return kind if isinstance(kind, str) else None

    def init_from(self, path: str | Path, kept: bool = False) -> None:
        """Start from the networks saved in another run's checkpoint (fine-tuning,
        for example on a new critic); the optimiser, history and step count start
        fresh.  ``kept``: start from each network's kept (best-validated) parameters
        instead of the last ones.  The architecture and ``n_networks`` must match."""
        if self.state.step:
            raise ValueError("init_from must be called before training starts")
        ck = read_training_state(path, kind=self._kind())
        try:
            self.ensemble.load_state_dict(ck["ensemble"])
            if kept:
                current = self.ensemble.stacked_state()
                with torch.no_grad():
                    for k, v in TrainState.from_dict(ck["state"]).best_params.items():
                        current[k].copy_(v)
        except (RuntimeError, KeyError, TypeError) as exc:
            raise CheckpointError(f"checkpoint {str(path)!r} holds no matching ensemble: {exc}") from exc
        self.state = TrainState.initial(self.n, self.ensemble.snapshot())

    def restore(self, path: str | Path) -> None:
        """Load a checkpoint written by :meth:`save` into this trainer, which must
        have been built with the same model factory and settings; ``fit`` then
        continues exactly where the saved run stopped."""
        ck = read_training_state(path, kind=self._kind())
        mine, theirs = self.config(), ck["config"]
        diff = {k: (theirs.get(k), v) for k, v in mine.items() if theirs.get(k) != v}
        if diff:
            raise CheckpointError(f"checkpoint {str(path)!r} was made with other settings "
                                  f"(checkpoint, this trainer): {diff}")
        try:
            state = TrainState.from_dict(ck["state"])
            self.ensemble.load_state_dict(ck["ensemble"])
        except (RuntimeError, TypeError, KeyError) as exc:
            raise CheckpointError(f"checkpoint {str(path)!r} holds another architecture: {exc}") from exc
        try:
            self.opt.load_state_dict(ck["optimizer"])
            self.gen.set_state(ck["rng"]["data"])
            torch.set_rng_state(ck["rng"]["torch"])
        except (RuntimeError, TypeError, KeyError, ValueError) as exc:
            raise CheckpointError(f"checkpoint {str(path)!r} holds an optimizer or RNG state that does not "
                                  f"fit this trainer: {exc}") from exc
        self.state, self.result = state, None
