import torch

from cntrain.baselines.gradient_oracle import train_gradient_oracle
from cntrain.tasks import pendulum as pend


def test_oracle_improves_the_pendulum_return() -> None:
    x_val = pend.sample_states(256, torch.Generator().manual_seed(1))
    res = train_gradient_oracle(
        lambda: pend.make_policy(horizon=10),
        pend.sample_states,
        lambda x, y: pend.rollout(x, y)[0],
        max_steps=300,
        val_inputs=x_val,
        eval_every=100,
        lr=3e-3,
        quiet=True,
    )
    torch.manual_seed(0)  # the oracle's initialisation for seed 0
    with torch.no_grad():
        init = float(pend.rollout(x_val, pend.make_policy(horizon=10)(x_val))[0].mean())
    # measured: untrained -59.7, best -51.3 (an 8.4 gain); the validation score is the same return
    assert res.best_val > init + 5 and res.best_val == max(row[0] for row in res.history.val_score)
    assert res.steps == 300 and res.stop_reason == "max_steps"
