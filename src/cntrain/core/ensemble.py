"""N independent networks stored as one stack of parameters and run together.

The user gives a factory ``() -> nn.Module``; it is called N times (each call
draws its own random initialisation).  The N parameter sets are stacked along a
new leading dimension (``torch.func.stack_module_state``) and kept as
``nn.Parameter``s of shape ``[N, ...]``, so one optimiser step updates all
networks and each network's slice receives gradient only from its own output.

Three ways to run the stack, all giving the same outputs and gradients:

* ``"vmap"``  -- ``torch.func.vmap`` over ``functional_call`` (any module);
* ``"loop"``  -- a plain Python loop of ``functional_call`` (reference path);
* ``"fused"`` -- batched matmuls for MLPs (``nn.Sequential`` of ``nn.Linear``
  and element-wise activations), with a hand-written backward that skips the
  rows whose output gradient is zero (:mod:`cntrain.core.fused_mlp`); the fast path.

``backend="auto"`` picks ``"fused"`` when the module is such an MLP and
``"vmap"`` otherwise.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Literal

import torch
from torch import Tensor, nn
from torch.func import functional_call, stack_module_state, vmap

from .critic import check_scores
from .fused_mlp import fused_mlp, supports_fused

__all__ = ["Backend", "StackedEnsemble", "EnsembleAverage", "BestByCritic", "is_fusable_mlp"]

Backend = Literal["auto", "fused", "vmap", "loop"]

def is_fusable_mlp(module: nn.Module) -> bool:
    """True for ``nn.Sequential`` of ``nn.Linear`` (with bias) and parameter-free
    element-wise layers whose derivative the fused backward knows (see
    :func:`cntrain.core.fused_mlp.supports_fused`), with no buffers."""
    if not isinstance(module, nn.Sequential) or len(module) == 0:
        return False
    if any(True for _ in module.buffers()):
        return False
    linears = [m for m in module if isinstance(m, nn.Linear)]
    if len({id(m) for m in linears}) != len(linears):
        return False  # a Linear used twice (tied weights)
    for layer in module:
        if isinstance(layer, nn.Linear):
            if layer.bias is None:
                return False
        elif not supports_fused(layer):
            return False
    return any(isinstance(layer, nn.Linear) for layer in module)


class StackedEnsemble(nn.Module):
    """N networks built by ``factory`` with stacked parameters ``[N, ...]``.

    ``forward(x: [B, *in]) -> y: [N, B, *out]``: every network sees the same input.
    Initialisation uses the torch global RNG as the factory does; call it inside
    ``torch.random.fork_rng`` with a seed for reproducible networks (the trainer
    does).
    """

    def __init__(
        self, factory: Callable[[], nn.Module], n_networks: int, backend: Backend = "auto"
    ) -> None:
        super().__init__()
        if n_networks < 1:
            raise ValueError(f"n_networks must be >= 1, got {n_networks}")
        members = [factory() for _ in range(n_networks)]
        for i, m in enumerate(members):
            if not isinstance(m, nn.Module):
                raise ValueError(
                    f"model factory must return an nn.Module, call {i} returned "
                    f"{type(m).__name__}"
                )
        if len({type(m) for m in members}) != 1 or len(
            {tuple((k, v.shape) for k, v in m.state_dict().items()) for m in members}
        ) != 1:
            raise ValueError("model factory must build identical architectures on every call")
        if not any(True for _ in members[0].parameters()):
            raise ValueError("model factory built a module with no parameters")
        params, buffers = stack_module_state(members)
        self.n_networks = n_networks
        self._names = list(params)
        # Module names may contain dots; keep a name map for nn.Module registration.
        self.stacked = nn.ParameterDict(
            {k.replace(".", "__"): nn.Parameter(v) for k, v in params.items()}
        )
        for k, v in buffers.items():
            self.register_buffer("buf__" + k.replace(".", "__"), v)
        self._buffer_names = list(buffers)
        # A parameter-free skeleton for functional_call and for materialising networks.
        # Kept out of the module tree (not a submodule) so .to(device) and state_dict skip it.
        object.__setattr__(self, "template", copy.deepcopy(members[0]).to("meta"))
        self.template: nn.Module
        self._fusable = is_fusable_mlp(members[0])
        # Fused path: the layers in order (shared modules repeated) and their parameter keys.
        named = [(k, m) for k, m in self.template._modules.items() if m is not None]
        self._fused_layers = tuple(m for _, m in named)
        self._fused_keys = [f"{name}__{p}" for name, layer in named
                            if isinstance(layer, nn.Linear) for p in ("weight", "bias")]
        self.backend: Backend = "auto"
        self.set_backend(backend)

    # -- parameter access ----------------------------------------------------
    def params(self) -> dict[str, Tensor]:
        """Stacked parameters by their module names, ``name -> [N, ...]``."""
        return {k: self.stacked[k.replace(".", "__")] for k in self._names}

    def buffers_by_name(self) -> dict[str, Tensor]:
        """Stacked buffers by their module names, ``name -> [N, ...]``."""
        return {k: getattr(self, "buf__" + k.replace(".", "__")) for k in self._buffer_names}

    def set_backend(self, backend: Backend) -> None:
        """Switch how the stack runs (auto | fused | vmap | loop); the results stay the same."""
        if backend not in ("auto", "fused", "vmap", "loop"):
            raise ValueError(f"backend must be auto|fused|vmap|loop, got {backend!r}")
        if backend == "fused" and not self._fusable:
            raise ValueError(
                "backend='fused' needs an nn.Sequential of nn.Linear and element-wise "
                "activations; use backend='vmap' for other modules"
            )
        if backend == "auto":
            backend = "fused" if self._fusable else "vmap"
        self.backend = backend

    # -- forward paths ---------------------------------------------------------
    def forward(self, x: Tensor) -> Tensor:
        """``x: [B, *in] -> y: [N, B, *out]``, every network on the same inputs."""
        if self.backend == "fused":
            return self._forward_fused(x)
        if self.backend == "vmap":
            return self._forward_vmap(x)
        return self._forward_loop(x)

    def _forward_fused(self, x: Tensor) -> Tensor:
        # x: [B, in] -> [N, B, out]; per Linear, h = b + h @ W^T batched over N.
        if x.dim() != 2:
            raise ValueError(f"the fused MLP path takes inputs [B, in_features], got {tuple(x.shape)}")
        return fused_mlp(x, self._fused_layers, [self.stacked[k] for k in self._fused_keys])

    def _forward_vmap(self, x: Tensor) -> Tensor:
        def one(p: dict[str, Tensor], b: dict[str, Tensor], inp: Tensor) -> Tensor:
            out: Tensor = functional_call(self.template, (p, b), (inp,))
            return out

        y: Tensor = vmap(one, in_dims=(0, 0, None), randomness="different")(
            self.params(), self.buffers_by_name(), x
        )
        return y

    def _forward_loop(self, x: Tensor) -> Tensor:
        params, bufs = self.params(), self.buffers_by_name()
        outs = [
            functional_call(
                self.template,
                ({k: v[i] for k, v in params.items()}, {k: v[i] for k, v in bufs.items()}),
                (x,),
            )
            for i in range(self.n_networks)
        ]
        return torch.stack(outs)

    # -- materialisation -------------------------------------------------------
    def network(self, i: int, stacked: dict[str, Tensor] | None = None) -> nn.Module:
        """An independent ``nn.Module`` holding network ``i`` (in eval mode).

        ``stacked``: a :meth:`snapshot` to take the parameters from (default: the
        current ones)."""
        if not 0 <= i < self.n_networks:
            raise ValueError(f"network index must be in [0, {self.n_networks}), got {i}")
        source = self.stacked_state() if stacked is None else stacked
        net = copy.deepcopy(self.template).to_empty(device=self._device())
        net.load_state_dict({k: v[i].detach().clone() for k, v in source.items()})
        return net.eval()

    def networks(self) -> list[nn.Module]:
        """All N networks as independent modules at their current parameters (eval mode)."""
        return [self.network(i) for i in range(self.n_networks)]

    def _device(self) -> torch.device:
        device: torch.device = next(iter(self.stacked.values())).device
        return device

    def stacked_state(self) -> dict[str, Tensor]:
        """Every stacked parameter and buffer by its module name (``name -> [N, ...]``,
        a stacked ``state_dict``), not copied."""
        return {**self.params(), **self.buffers_by_name()}

    def snapshot(self) -> dict[str, Tensor]:
        """Detached copy of :meth:`stacked_state` (for best-so-far tracking)."""
        return {k: v.detach().clone() for k, v in self.stacked_state().items()}


class EnsembleAverage(nn.Module):
    """Inference by averaging the outputs of several networks (the paper's future work)."""

    def __init__(self, networks: list[nn.Module]) -> None:
        super().__init__()
        self.members = nn.ModuleList(networks)

    def forward(self, x: Tensor) -> Tensor:
        """``x: [B, *in] -> [B, *out]``: the mean of the members' outputs."""
        return torch.stack([m(x) for m in self.members]).mean(dim=0)


class BestByCritic(nn.Module):
    """Inference with all N networks, keeping for each input the output the critic
    scores highest (beyond the paper, which keeps one network; the joint-range
    ensemble of its Table 3 picks its member the same way).  It costs N forward
    passes and one critic call per batch, so it needs the critic at inference;
    NaN/inf scores rank last.  A checkpoint holds data only, so it saves with its critic's
    spec when the critic has a registered one (cntrain's ``ReachCritic``); with any other critic
    load it with ``cntrain.load(path, model=factory)``."""

    def __init__(self, networks: list[nn.Module], critic: Callable[[Tensor, Tensor], Tensor]) -> None:
        super().__init__()
        self.members = nn.ModuleList(networks)
        self.critic = critic

    def forward(self, x: Tensor) -> Tensor:
        """``x: [B, *in] -> y: [B, *out]``, row b from the member with the best score for x[b]."""
        y = torch.stack([m(x) for m in self.members])  # [N, B, *out]
        with torch.no_grad():
            scores, _ = check_scores(self.critic(x, y), len(self.members), x.shape[0], self.critic, "worst")
        best = scores.argmax(dim=0)  # [B]
        return y[best, torch.arange(x.shape[0], device=y.device)]
