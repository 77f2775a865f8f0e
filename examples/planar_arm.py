"""Your own task in ~20 lines: reach a target with a 2-link planar arm, from a score only.

Run: .venv/bin/python examples/planar_arm.py
"""

import torch

import cntrain


def fk(q: torch.Tensor) -> torch.Tensor:  # q: [..., 2] joint angles -> [..., 2] hand position
    a, b = q[..., 0], q[..., 0] + q[..., 1]
    return torch.stack([torch.cos(a) + 0.7 * torch.cos(b), torch.sin(a) + 0.7 * torch.sin(b)], dim=-1)


def sample(batch_size: int, generator: torch.Generator) -> torch.Tensor:  # reachable targets [B, 2]
    return fk(torch.rand(batch_size, 2, generator=generator) * torch.pi)


def critic(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # x: [B, 2], y: [N, B, 2] -> [N, B]
    return -(fk(y) - x).norm(dim=-1)  # a black box to CNT: never differentiated


def reach_error(network: torch.nn.Module, x: torch.Tensor) -> float:
    with torch.no_grad():
        return float((fk(network(x)) - x).norm(dim=-1).mean())


TASK = cntrain.Task("planar-arm", sample=sample, critic=critic,
                    make_network=lambda: cntrain.mlp(2, [64, 64], 2))


def main(steps: int = 3000) -> float:
    trainer = TASK.trainer(n_networks=3, lr=1e-3, batch_size=256, seed=0, quiet=True)
    x_val = TASK.inputs(1000, seed=1)
    result = trainer.fit(TASK.sample, max_steps=steps, val_inputs=x_val, eval_every=250, patience=10)
    error = reach_error(result.network, x_val)
    print(f"mean reach error after {result.steps} steps: {error:.4f} (arm length 1.7)")
    return error


if __name__ == "__main__":
    main()
