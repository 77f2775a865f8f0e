import math

import pytest
import torch

from cntrain.tasks import griewank as task


def test_function_values() -> None:
    x = torch.tensor([0.0, math.pi, 600.0, -600.0])
    expected = [0.0, 1 + math.pi**2 / 4000 + 1, 1 + 90 - math.cos(600), 1 + 90 - math.cos(600)]
    torch.testing.assert_close(task.griewank(x), torch.tensor(expected))


def test_sampler_range_and_seed() -> None:
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    x = task.sample(10_000, g1)
    assert x.shape == (10_000, 1) and x.min() >= -600 and x.max() <= 600 and x.std() > 300
    assert torch.equal(x, task.sample(10_000, g2))


def test_critic_is_negative_abs_error() -> None:
    x = torch.tensor([[0.0], [math.pi]])
    f = task.griewank(x)
    y = torch.stack([f, f + 0.5, f - 2.0])  # [3, 2, 1]
    torch.testing.assert_close(task.critic(x, y), torch.tensor([[0.0, 0.0], [-0.5, -0.5], [-2.0, -2.0]]))


def test_network_maps_raw_inputs() -> None:
    net = task.make_network((8, 8), input_scale=1 / 600, output_scale=2.0, output_shift=3.0)
    assert net(torch.zeros(4, 1)).shape == (4, 1)
    plain = torch.nn.Sequential(*list(net)[1:-1])
    x = torch.tensor([[600.0]])
    torch.testing.assert_close(net(x), 3.0 + 2.0 * plain(x / 600))


def test_abs_errors_of_exact_model_are_zero() -> None:
    class Exact(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return task.griewank(x)

    assert float(task.abs_errors(Exact(), task.test_inputs(100)).max()) == 0.0


def test_task_bundles_table_1() -> None:
    t = task.task((8, 8), n_test=300, test_seed=5)
    assert t.name == "griewank" and t.paper["phi"] == {"mean": 0.125, "std": 0.022}
    torch.testing.assert_close(t.inputs(300, 5), task.test_inputs(300, 5))
    assert t.make_network()(torch.zeros(4, 1)).shape == (4, 1)
    assert t.evaluate is not None

    class Exact(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return task.griewank(x)

    class Zero(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return torch.zeros_like(x)

    assert t.evaluate(Exact()) == {"mean": 0.0, "std": 0.0, "median": 0.0, "max": 0.0}
    f = task.griewank(task.test_inputs(300, 5))
    assert t.evaluate(Zero())["mean"] == pytest.approx(float(f.abs().mean()))
    assert t.evaluate(Zero())["max"] == pytest.approx(float(f.abs().max()))
