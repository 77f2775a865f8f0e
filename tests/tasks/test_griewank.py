import math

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


def test_spread_init_places_breakpoints_in_range() -> None:
    torch.manual_seed(0)
    net = task.make_network((64,), input_scale=1 / 600, spread_init=True)
    first = net[1]
    knots = (-first.bias / first.weight.squeeze(1)).detach()
    assert knots.abs().max() <= 1.0 and knots.std() > 0.4


def test_abs_errors_of_exact_model_are_zero() -> None:
    class Exact(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return task.griewank(x)

    assert float(task.abs_errors(Exact(), task.test_inputs(100)).max()) == 0.0


def test_spread_slope_sets_first_layer_magnitude() -> None:
    torch.manual_seed(0)
    net = task.make_network((32,), spread_init=True, spread_slope=50.0)
    assert torch.all(net[1].weight.abs() == 50.0)
