"""Network builders shared by tasks, baselines and examples, and networks as data.

:func:`module_spec` describes a module built from cntrain's layers (``nn.Sequential``, ``Linear``,
the element-wise activations, :class:`Affine`, the ensembles, cntrain's task policies) as plain
data and :func:`build_module` rebuilds it, so a checkpoint stores a network without pickling code;
:func:`register_module` adds a class of your own."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["Affine", "mlp", "register_module", "module_spec", "build_module"]


def mlp(
    in_features: int, hidden: Sequence[int], out_features: int, out_activation: nn.Module | None = None
) -> nn.Sequential:
    """Feed-forward ReLU network ``in -> hidden... -> out`` (the paper's architecture:
    ``hidden=(200, 200, 200)`` for Griewank and FK).  A plain ``nn.Sequential`` of
    ``Linear``/``ReLU``, so stacked ensembles take the fused batched-matmul path."""
    if in_features < 1 or out_features < 1 or any(h < 1 for h in hidden):
        raise ValueError(f"layer sizes must be >= 1, got in={in_features}, hidden={list(hidden)}, "
                         f"out={out_features}")
    layers: list[nn.Module] = []
    width = in_features
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, out_features))
    if out_activation is not None:
        layers.append(out_activation)
    return nn.Sequential(*layers)


class Affine(nn.Module):
    """Fixed element-wise ``x * scale + shift`` (no parameters): input and output
    scaling inside a network, so the network maps raw inputs to raw outputs and a
    saved network needs no separate pre/post-processing.  ``scale``/``shift`` are
    numbers or per-feature sequences (last dimension), e.g. joint limits
    ``mid + half_range * tanh(h)`` for IK outputs."""

    elementwise = True  # lets stacked ensembles keep the fused path

    def __init__(self, scale: float | Sequence[float], shift: float | Sequence[float] = 0.0) -> None:
        super().__init__()
        self.scale: float | tuple[float, ...] = (
            float(scale) if isinstance(scale, (int, float)) else tuple(float(v) for v in scale))
        self.shift: float | tuple[float, ...] = (
            float(shift) if isinstance(shift, (int, float)) else tuple(float(v) for v in shift))

    def _as(self, v: float | tuple[float, ...], like: Tensor) -> Tensor | float:
        return v if isinstance(v, float) else torch.tensor(v, dtype=like.dtype, device=like.device)

    def forward(self, x: Tensor) -> Tensor:
        """``x * scale + shift``, element-wise over the last dimension."""
        return x * self._as(self.scale, x) + self._as(self.shift, x)

    def grad_from_output(self, out: Tensor) -> Tensor | float:
        """Derivative w.r.t. the input (used by the fused backward)."""
        return self._as(self.scale, out)

    def extra_repr(self) -> str:
        """``scale=..., shift=...`` in the module's printout."""
        return f"scale={self.scale}, shift={self.shift}"


# -- networks as data: specs that rebuild a module without running any code from a file -----------

ToSpec = Callable[[Any], "dict[str, Any] | None"]
FromSpec = Callable[[dict[str, Any]], Any]
_REGISTRY: dict[str, tuple[type, ToSpec, FromSpec]] = {}  # spec "type" -> (class, to_spec, from_spec)
_BY_CLASS: dict[type, str] = {}


def register_module(cls: type, to_spec: ToSpec, from_spec: FromSpec, name: str | None = None) -> None:
    """Let checkpoints store ``cls`` as data: ``to_spec(obj) -> dict | None`` (plain JSON data
    besides the parameters and buffers, which travel in the state dict; None: this instance cannot
    be described) and ``from_spec(dict) -> obj`` (a fresh object whose state dict is then loaded).
    ``name`` (default ``module.QualName``) is the spec's ``"type"``."""
    key = name or f"{cls.__module__}.{cls.__qualname__}"
    _REGISTRY[key] = (cls, to_spec, from_spec)
    _BY_CLASS[cls] = key


def _key_of(obj: object) -> str | None:
    cls = type(obj)
    if cls not in _BY_CLASS:
        registrar = _LAZY.get(f"{cls.__module__}.{cls.__qualname__}")
        if registrar is not None:
            registrar()
    return _BY_CLASS.get(cls)


def module_spec(obj: object) -> dict[str, Any] | None:
    """The spec of a module (or of a registered critic) as plain data, ``{"type": ..., ...}``; None
    when its class (or one of its parts) is not registered: then only a user's factory rebuilds it."""
    key = _key_of(obj)
    if key is None:
        return None
    spec = _REGISTRY[key][1](obj)
    return None if spec is None else {"type": key, **spec}


def build_module(spec: dict[str, Any]) -> Any:
    """A fresh object from :func:`module_spec`'s data (the torch RNG is left as it was)."""
    if not isinstance(spec, dict) or not isinstance(spec.get("type"), str):
        raise ValueError(f"a network spec must be a dict with a 'type', got {type(spec).__name__}")
    key = spec["type"]
    if key not in _REGISTRY and key in _LAZY:
        _LAZY[key]()
    if key not in _REGISTRY:
        raise ValueError(f"unknown network type {key!r} (not a cntrain layer); pass model=FACTORY")
    with torch.random.fork_rng(devices=[]):
        return _REGISTRY[key][2](spec)


def _children(layers: Iterable[nn.Module]) -> list[dict[str, Any]] | None:
    specs = [module_spec(m) for m in layers]
    return None if any(s is None for s in specs) else [s for s in specs if s is not None]


def _build_all(specs: list[dict[str, Any]]) -> list[nn.Module]:
    built = [build_module(s) for s in specs]
    if not all(isinstance(m, nn.Module) for m in built):
        raise ValueError("a layer spec does not describe a module")
    return built


def _plain(v: float | tuple[float, ...]) -> float | list[float]:
    return v if isinstance(v, float) else list(v)


def _sequential(m: nn.Sequential) -> dict[str, Any] | None:
    if [k for k in m._modules] != [str(i) for i in range(len(m))]:
        return None  # named children (an OrderedDict): keys would differ
    layers = _children(m)
    return None if layers is None else {"layers": layers}


def _linear(m: nn.Linear) -> dict[str, Any]:
    return {"in": m.in_features, "out": m.out_features, "bias": m.bias is not None}


def _flatten(m: nn.Flatten) -> dict[str, Any]:
    return {"start_dim": m.start_dim, "end_dim": m.end_dim}


def _int(spec: dict[str, Any], key: str) -> int:
    v = spec[key]
    if not isinstance(v, int) or isinstance(v, bool):
        raise ValueError(f"spec field {key!r} must be an integer, got {v!r}")
    return v


def _floats(v: Any) -> float | tuple[float, ...]:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    if isinstance(v, list) and all(isinstance(e, (int, float)) and not isinstance(e, bool) for e in v):
        return tuple(float(e) for e in v)
    raise ValueError(f"Affine scale/shift must be numbers or lists of numbers, got {v!r}")


def _simple(cls: type[nn.Module]) -> None:
    register_module(cls, lambda m: {}, lambda s: cls(), name=cls.__name__)


register_module(nn.Sequential, _sequential, lambda s: nn.Sequential(*_build_all(s["layers"])), "Sequential")
register_module(nn.Linear, _linear, lambda s: nn.Linear(_int(s, "in"), _int(s, "out"), bias=bool(s["bias"])),
                "Linear")
register_module(nn.Flatten, _flatten, lambda s: nn.Flatten(_int(s, "start_dim"), _int(s, "end_dim")),
                "Flatten")
register_module(nn.LeakyReLU, lambda m: {"negative_slope": float(m.negative_slope)},
                lambda s: nn.LeakyReLU(float(s["negative_slope"])), "LeakyReLU")
register_module(nn.Hardtanh, lambda m: {"min_val": float(m.min_val), "max_val": float(m.max_val)},
                lambda s: nn.Hardtanh(float(s["min_val"]), float(s["max_val"])), "Hardtanh")
for _cls in (nn.ReLU, nn.Tanh, nn.Sigmoid, nn.Identity, nn.SiLU):
    _simple(_cls)
register_module(Affine, lambda m: {"scale": _plain(m.scale), "shift": _plain(m.shift)},
                lambda s: Affine(_floats(s["scale"]), _floats(s["shift"])), "Affine")


# cntrain's own classes outside this module, registered on first use (so that importing cntrain
# imports no task): the spec's "type" is the class's full name, and only these names import code.
def _reach_critic() -> None:
    from .tasks.ik import ReachCritic
    from .tasks.kinematics import KinematicChain

    register_module(ReachCritic, lambda c: {"chain": c.chain_spec},
                    lambda s: ReachCritic(KinematicChain.from_dict(s["chain"])),
                    "cntrain.tasks.ik.ReachCritic")


def _closest_reach() -> None:
    from .baselines.ik import ClosestReach
    from .tasks.kinematics import KinematicChain

    def to_spec(m: ClosestReach) -> dict[str, Any] | None:
        members = _children(m.members)
        chain = getattr(m.critic, "chain_spec", None)
        return None if members is None or chain is None else {"members": members, "chain": chain}

    register_module(ClosestReach, to_spec,
                    lambda s: ClosestReach(_build_all(s["members"]), KinematicChain.from_dict(s["chain"])),
                    "cntrain.baselines.ik.ClosestReach")


def _conv_policy() -> None:
    from .tasks.drum_plant import DrumConfig, PlantParams
    from .tasks.drum_policy import ConvPolicy

    def to_spec(m: ConvPolicy) -> dict[str, Any] | None:
        convs = [layer for layer in m.body if isinstance(layer, nn.Conv1d)]
        if not isinstance(m.cfg, DrumConfig) or len(convs) < 1:
            return None
        return {"cfg": dataclasses.asdict(m.cfg), "channels": [c.out_channels for c in convs[:-1]],
                "kernel": convs[0].kernel_size[0] if len(convs) > 1 else 1, "scale": float(m.scale)}

    def from_spec(s: dict[str, Any]) -> ConvPolicy:
        cfg = DrumConfig(**{**s["cfg"], "plant": PlantParams(**s["cfg"]["plant"])})
        policy = ConvPolicy(cfg, [int(c) for c in s["channels"]], _int(s, "kernel"))
        policy.scale = float(s["scale"])  # exactly the saved bound (headroom * command_scale)
        return policy

    register_module(ConvPolicy, to_spec, from_spec, "cntrain.tasks.drum_policy.ConvPolicy")


_LAZY: dict[str, Callable[[], None]] = {
    "cntrain.tasks.ik.ReachCritic": _reach_critic,
    "cntrain.baselines.ik.ClosestReach": _closest_reach,
    "cntrain.tasks.drum_policy.ConvPolicy": _conv_policy,
}
