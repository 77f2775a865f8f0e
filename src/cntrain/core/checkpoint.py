"""Checkpoint files that hold data only, and ``cntrain.load``.

A checkpoint (format 2) is one file::

    CNTRAIN-CHECKPOINT 2\\n
    <hex SHA-256 of every byte after this line>\\n
    <one line of JSON: format, version, task kind, what it holds, specs, config, plain state>\\n
    <payload: torch.save bytes of tensors and plain containers>

The payload is read with ``torch.load(weights_only=True)``, which builds tensors, numbers,
strings and containers and nothing else, and networks are rebuilt from their spec (plain data,
:func:`cntrain.nets.module_spec`) or from the factory the caller passes (``model=``): loading a
checkpoint runs no code from the file.  The hash is checked before anything is parsed, so a
damaged or truncated file is refused (:class:`CheckpointError`) instead of loading wrong
weights.  Files are written to a temporary file in the same folder, flushed to disk and renamed
over the target, so a crash never leaves a half-written checkpoint under the real name; the
next save to that name removes the temporary files a killed process left behind.

Format-1 checkpoints (pickles of modules) are refused with the command that converts one you
trust: ``cntrain convert OLD NEW --trust``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None  # type: ignore[assignment]

from ..nets import _build_all, _children, build_module, module_spec, register_module
from .ensemble import BestByCritic, EnsembleAverage

__all__ = ["FORMAT", "VERSION", "MAGIC", "CheckpointError", "UnbuiltModule", "write_checkpoint",
           "save_network", "read_checkpoint", "read_training_state", "check_plain", "load",
           "inference_network", "check_network_io", "convert",
           "atomic_write_text"]

FORMAT = "cntrain-checkpoint"
VERSION = 2
MAGIC = b"CNTRAIN-CHECKPOINT 2\n"
_CONVERT = "if it is an old cntrain checkpoint you trust, convert it with: cntrain convert OLD NEW --trust"


class CheckpointError(ValueError):
    """A file that is not a readable cntrain checkpoint (damaged, truncated, foreign, old format,
    another task's, or holding a network this call cannot rebuild); the message names the file and
    what to do."""


@dataclass
class UnbuiltModule:
    """A saved network whose class has no spec (a user's own module): its class name and state
    dict; ``cntrain.load(path, model=factory)`` rebuilds it."""

    class_name: str
    state_dict: dict[str, Tensor]


def _members(m: nn.Module) -> list[dict[str, Any]] | None:
    return _children(m.members)  # type: ignore[arg-type]


def _best_by_critic(m: BestByCritic) -> dict[str, Any] | None:
    members, critic = _members(m), module_spec(m.critic)
    return None if members is None or critic is None else {"members": members, "critic": critic}


register_module(EnsembleAverage, lambda m: None if (s := _members(m)) is None else {"members": s},
                lambda s: EnsembleAverage(_build_all(s["members"])), "EnsembleAverage")
register_module(BestByCritic, _best_by_critic,
                lambda s: BestByCritic(_build_all(s["members"]), build_module(s["critic"])), "BestByCritic")


# -- writing ----------------------------------------------------------------------------------------
def _remove_orphans(path: Path) -> None:
    """Temporary files of earlier saves to ``path`` that a killed process left: only ours
    (``.NAME.<random>.tmp`` next to it) and only those no live save holds (each save keeps an
    exclusive ``flock`` on its temporary file, which the system drops when the process dies)."""
    if fcntl is None:
        return  # no flock: a temporary file in use cannot be told from an orphan
    pattern = re.compile(rf"\.{re.escape(path.name)}\.[A-Za-z0-9_]+\.tmp")
    try:
        candidates = [p for p in path.parent.iterdir() if pattern.fullmatch(p.name)]
    except OSError:
        return  # cleaning up is a courtesy; the save itself reports real errors
    for p in candidates:
        try:
            fd = os.open(p, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            if os.path.samestat(os.fstat(fd), os.lstat(p)):
                p.unlink()
        except OSError:
            pass  # a save in progress (locked), or already gone
        finally:
            os.close(fd)


def _atomic_replace(path: Path, write: Callable[[Any], Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphans(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            if fcntl is not None:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX)  # ours while we write: not an orphan
            write(f)
            f.flush()
            os.fsync(f.fileno())
            os.chmod(tmp, 0o644)  # mkstemp makes files private; results are for people to read
            if fcntl is not None:
                os.replace(tmp, path)  # still locked: no other save's clean-up can remove it first
        if fcntl is None:
            os.replace(tmp, path)  # where open files cannot be renamed
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write a text file through a temporary file and a rename."""
    _atomic_replace(Path(path), lambda f: f.write(text.encode()))


class _Packer:
    """Plain data -> JSON-ready data, tensors and networks moved into the payload by reference."""

    def __init__(self) -> None:
        self.tensors: list[Tensor] = []

    def tensor(self, t: Tensor) -> dict[str, int]:
        self.tensors.append(t.detach().cpu())
        return {"$tensor": len(self.tensors) - 1}

    def module(self, m: nn.Module) -> dict[str, Any]:
        cls = type(m)
        return {"$module": {"class": f"{cls.__module__}.{cls.__qualname__}", "spec": module_spec(m),
                            "state": {k: self.tensor(v) for k, v in m.state_dict().items()}}}

    def pack(self, value: Any, where: str) -> Any:
        if isinstance(value, Tensor):
            return self.tensor(value)
        if isinstance(value, nn.Module):
            return self.module(value)
        if isinstance(value, dict):
            if not all(isinstance(k, str) for k in value):
                raise ValueError(f"{where}: checkpoint data must have string keys, got {list(value)[:5]}")
            return {k: self.pack(v, f"{where}[{k!r}]") for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [self.pack(v, f"{where}[{i}]") for i, v in enumerate(value)]
        if isinstance(value, os.PathLike):
            return os.fspath(value)
        if value is None or isinstance(value, (str, bool, int, float)):
            return value
        if hasattr(value, "item") and callable(value.item):  # numpy scalars
            return self.pack(value.item(), where)
        raise ValueError(f"{where}: a checkpoint holds plain data only (dict, list, str, number, bool, "
                         f"None, tensors, networks), got {type(value).__name__}")


def write_checkpoint(path: str | os.PathLike[str], meta: dict[str, Any], raw: dict[str, Any] | None = None
                     ) -> None:
    """Write a format-2 checkpoint atomically: ``meta`` (plain data; tensors and networks in it go
    to the payload) and ``raw`` (tensors and plain containers stored as they are in the payload,
    e.g. an optimizer's state dict with integer keys)."""
    packer = _Packer()
    packed = packer.pack(meta, "checkpoint")
    buf = io.BytesIO()
    torch.save({"tensors": packer.tensors, "raw": dict(raw or {})}, buf)
    payload = buf.getvalue()
    head = {"format": FORMAT, "version": VERSION, **packed, "payload_bytes": len(payload)}
    line = json.dumps(head, separators=(",", ":")).encode() + b"\n"
    h = hashlib.sha256(line)
    h.update(payload)
    digest = h.hexdigest().encode()
    _atomic_replace(Path(path), lambda f: (f.write(MAGIC), f.write(digest + b"\n"), f.write(line),
                                           f.write(payload)))


def save_network(path: str | os.PathLike[str], network: nn.Module, *, kind: str | None = None,
                 **extra: Any) -> None:
    """Write a checkpoint holding one inference network (a baseline's, or a trained network kept
    apart from its trainer) and plain data ``extra`` (history, wall time, config, more networks...);
    ``kind``: the task it solves (``"pendulum"``, ``"ik"``...; default ``extra["task"]["kind"]``
    where given), which :func:`load` can insist on.  It loads with :func:`load` and
    :func:`read_checkpoint` like a trainer's checkpoint."""
    reserved = {"format", "version", "inference", "kind", "holds", "extra", "payload_bytes"} & set(extra)
    if reserved:
        raise ValueError(f"save_network: {sorted(reserved)} are set by the checkpoint itself")
    if not isinstance(network, nn.Module):
        raise ValueError(f"save_network needs an nn.Module, got {type(network).__name__}")
    task = extra.get("task")
    if kind is None and isinstance(task, dict) and isinstance(task.get("kind"), str):
        kind = task["kind"]
    write_checkpoint(path, {"kind": kind, "holds": "network", "inference": network, "extra": extra})


# -- reading ----------------------------------------------------------------------------------------
def _fail(p: Path, why: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {str(p)!r} {why}")


def _read_raw(p: Path) -> tuple[dict[str, Any], list[Tensor], dict[str, Any]]:
    """``(metadata, tensors, raw payload entries)`` of a format-2 file, every check done."""
    if not p.is_file():
        if p.exists():
            raise _fail(p, "is not a file; pass a checkpoint file")
        raise FileNotFoundError(f"checkpoint {str(p)!r} does not exist; check the path")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise _fail(p, f"cannot be read ({exc.strerror or exc})") from None
    if not data.startswith(MAGIC):
        if data[:2] == b"PK" or data[:1] == b"\x80":
            raise _fail(p, "is not a cntrain checkpoint of format 2 but a pickle (an old-format checkpoint "
                        f"or a foreign file), which is not read because unpickling can run code; {_CONVERT}")
        if data.startswith(b"CNTRAIN-CHECKPOINT "):
            version = data[19:data.find(b"\n")][:20].decode("ascii", "replace")
            raise _fail(p, f"has format version {version!r}; this cntrain reads version {VERSION}")
        if 0 < len(data) < len(MAGIC) and MAGIC.startswith(data):
            raise _fail(p, "is truncated; use another checkpoint or retrain")
        raise _fail(p, "is not a cntrain checkpoint (no CNTRAIN-CHECKPOINT header); pass a file written "
                    "by CollaborativeTrainer.save or cntrain.save_network")
    view, start = memoryview(data), len(MAGIC) + 65  # no copies of a large file
    digest = bytes(view[len(MAGIC):start - 1])
    actual = hashlib.sha256(view[start:]).hexdigest().encode()
    if data.find(b"\n", len(MAGIC)) != start - 1 or actual != digest:
        raise _fail(p, "is truncated or damaged (its SHA-256 does not match its content); use another "
                    "checkpoint or retrain")
    end = data.find(b"\n", start)
    end = len(data) if end < 0 else end
    head, payload = bytes(view[start:end]), view[end + 1:]
    try:
        meta = json.loads(head)
    except (ValueError, RecursionError):  # a hashed file never gets here unless written by hand
        raise _fail(p, "has unreadable metadata; use another checkpoint") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise _fail(p, f"has no {FORMAT!r} version {VERSION} metadata")
    if meta.get("payload_bytes") != len(payload):
        raise _fail(p, "is truncated or damaged (payload length); use another checkpoint or retrain")
    try:
        loaded = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any failure of the data-only reader is a bad file
        raise _fail(p, f"holds a payload that is not plain tensor data ({type(exc).__name__})") from None
    if (not isinstance(loaded, dict) or not isinstance(loaded.get("tensors"), list)
            or not all(isinstance(t, Tensor) for t in loaded["tensors"])
            or not isinstance(loaded.get("raw"), dict)):
        raise _fail(p, "holds a payload of the wrong layout")
    return meta, loaded["tensors"], loaded["raw"]


class _Unpacker:
    def __init__(self, p: Path, tensors: list[Tensor], model: Callable[[], nn.Module] | None,
                 build: bool) -> None:
        self.p, self.tensors, self.model, self.build = p, tensors, model, build

    def unpack(self, value: Any, top: bool = False) -> Any:
        if isinstance(value, dict):
            if set(value) == {"$tensor"}:
                i = value["$tensor"]
                if not isinstance(i, int) or not 0 <= i < len(self.tensors):
                    raise _fail(self.p, "refers to a tensor it does not hold")
                return self.tensors[i]
            if set(value) == {"$module"}:
                return self.module(value["$module"], top)
            return {k: self.unpack(v) for k, v in value.items()}
        if isinstance(value, list):
            return [self.unpack(v) for v in value]
        return value

    def module(self, entry: Any, top: bool) -> nn.Module | UnbuiltModule:
        if not isinstance(entry, dict) or not isinstance(entry.get("state"), dict):
            raise _fail(self.p, "holds a network entry of the wrong layout")
        state = self.unpack(entry["state"])
        if not all(isinstance(v, Tensor) for v in state.values()):
            raise _fail(self.p, "holds a network state that is not tensors")
        name, spec = str(entry.get("class")), entry.get("spec")
        factory = self.model if top else None
        if not self.build or (spec is None and factory is None):
            return UnbuiltModule(name, state)
        try:
            net = factory() if factory is not None else build_module(spec)  # type: ignore[arg-type]
        except (ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
            raise _fail(self.p, f"holds a {name} network whose spec cannot be rebuilt ({exc})") from None
        if not isinstance(net, nn.Module):
            raise CheckpointError(f"model= must build an nn.Module, got {type(net).__name__}")
        try:
            net.load_state_dict(state, strict=True)
        except (RuntimeError, ValueError, KeyError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise _fail(self.p, f"holds a {name} network that does not fit "
                        f"{'model=' if factory is not None else 'its spec'}: {first}") from None
        return net.eval()


def _check_kind(p: Path, meta: dict[str, Any], kind: str | None) -> None:
    have = meta.get("kind")
    if kind is not None and have is not None and have != kind:
        raise _fail(p, f"is a {have} checkpoint, not {kind}; pass a checkpoint of the {kind} task")


def read_checkpoint(path: str | os.PathLike[str], kind: str | None = None,
                    model: Callable[[], nn.Module] | None = None, build: bool = True) -> dict[str, Any]:
    """Read and check a checkpoint: its metadata with every tensor and network in place
    (``"inference"``, and for a trainer's ``"config"``, ``"state"``, ``"task"``...; a network's
    plain extras at the top level too, as :func:`save_network` was given them).  Networks without
    a spec come back as :class:`UnbuiltModule` unless ``model`` (a factory for the inference
    network) is given; ``build=False`` rebuilds none.  ``kind``: refuse another task's checkpoint.
    Any problem with the file raises :class:`CheckpointError` (missing: ``FileNotFoundError``)."""
    p = Path(path)
    meta, tensors, raw = _read_raw(p)
    _check_kind(p, meta, kind)
    un = _Unpacker(p, tensors, model, build)
    try:
        out: dict[str, Any] = {}
        for key, value in meta.items():
            out[key] = un.unpack(value, top=key == "inference")
        if isinstance(out.get("extra"), dict):
            out = {**out.pop("extra"), **out}
        out.update(raw)
    except CheckpointError:
        raise
    except (TypeError, AttributeError, KeyError, ValueError, RecursionError) as exc:
        raise _fail(p, f"has metadata of the wrong layout ({type(exc).__name__})") from None
    return out


def read_training_state(path: str | os.PathLike[str], kind: str | None = None) -> dict[str, Any]:
    """A trainer's checkpoint (:meth:`CollaborativeTrainer.save`) with its parts checked: ``config``,
    ``ensemble``, ``optimizer``, ``rng``, ``state`` (networks are not rebuilt)."""
    p = Path(path)
    ck = read_checkpoint(p, kind=kind, build=False)
    if ck.get("holds") != "trainer":
        raise _fail(p, "holds one network (cntrain.save_network), not a trainer's state; read it with "
                    "cntrain.load, or pass a checkpoint written by CollaborativeTrainer.save")
    rng, state = ck.get("rng"), ck.get("state")
    ensemble = ck.get("ensemble")
    ok = (isinstance(ck.get("config"), dict) and isinstance(ck.get("optimizer"), dict)
          and isinstance(ensemble, dict) and all(isinstance(v, Tensor) for v in ensemble.values())
          and isinstance(rng, dict) and all(isinstance(rng.get(k), Tensor) for k in ("data", "torch"))
          and isinstance(state, dict) and isinstance(state.get("history"), dict)
          and isinstance(state.get("best_params"), dict))
    if not ok:
        raise _fail(p, "has a trainer state of the wrong layout")
    return ck


def check_plain(value: Any, where: str) -> None:
    """Raise ``ValueError`` naming ``where`` unless ``value`` is data a checkpoint can hold."""
    _Packer().pack(value, where)


def load(path: str | os.PathLike[str], model: Callable[[], nn.Module] | None = None,
         kind: str | None = None) -> nn.Module:
    """The inference network saved in a checkpoint (in eval mode).  Networks built from cntrain's
    layers are rebuilt from the spec in the file; a network of your own class needs ``model``, a
    factory of the same architecture (e.g. the one you trained with), whose state is then loaded
    (strict).  ``kind``: refuse a checkpoint of another task (e.g. ``kind="pendulum"``)."""
    p = Path(path)
    return inference_network(read_checkpoint(p, kind=kind, model=model), p)


def inference_network(ck: dict[str, Any], path: str | os.PathLike[str]) -> nn.Module:
    """The inference network of :func:`read_checkpoint`'s result ``ck`` (read from ``path``)."""
    p = Path(path)
    net = ck.get("inference")
    if isinstance(net, UnbuiltModule):
        raise _fail(p, f"holds a network of class {net.class_name}, which has no spec in cntrain; rebuild "
                    "it with cntrain.load(path, model=FACTORY) (FACTORY: the function that made it)")
    if not isinstance(net, nn.Module):
        raise _fail(p, "holds no inference network")
    return net


def check_network_io(net: nn.Module, path: str | Path, n_in: int, n_out: int | None, inputs: str, outputs: str
             ) -> int:
    """Run ``net`` once on zeros ``[1, n_in]``; a network of other input or output width (``n_out``;
    None: any) is a :class:`CheckpointError` naming the file.  Returns the output width."""
    try:
        with torch.no_grad():
            y = net(torch.zeros(1, n_in))
    except (RuntimeError, ValueError, IndexError, TypeError) as exc:
        first = next(iter(m.in_features for m in net.modules() if isinstance(m, nn.Linear)), None)
        width = f" (its first layer takes {first})" if first is not None else ""
        raise CheckpointError(f"checkpoint {str(path)!r} holds a network that does not take {n_in} inputs "
                              f"({inputs}){width}: {str(exc).splitlines()[0] if str(exc) else exc!r}; "
                              "pass a checkpoint of this task") from None
    if not isinstance(y, Tensor) or y.dim() != 2 or y.shape[0] != 1 or n_out not in (None, y.shape[1]):
        shape = tuple(y.shape) if isinstance(y, Tensor) else type(y).__name__
        raise CheckpointError(f"checkpoint {str(path)!r} holds a network whose output for [1, {n_in}] inputs "
                              f"is {shape}, not [1, {n_out if n_out is not None else 'H'}] ({outputs}); "
                              "pass a checkpoint of this task")
    return int(y.shape[1])

# -- old files --------------------------------------------------------------------------------------
def convert(old: str | os.PathLike[str], new: str | os.PathLike[str], trust: bool = False) -> str:
    """Rewrite a format-1 checkpoint (a pickle) as format 2; returns what it held.  It unpickles
    the old file, which runs whatever code the file names: ``trust=True`` says you know where the
    file comes from."""
    if not trust:
        raise CheckpointError(f"converting {str(old)!r} unpickles it, which runs any code inside it; "
                              "pass --trust (trust=True) only for a file you trust")
    p = Path(old)
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint {str(p)!r} does not exist; check the path")
    with p.open("rb") as f:
        if f.read(len(MAGIC)) == MAGIC:
            raise _fail(p, "is already in format 2; nothing to convert")
    try:
        obj = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - anything an arbitrary pickle raises
        raise _fail(p, f"cannot be read as an old checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT or obj.get("version") != 1:
        raise _fail(p, "is not an old (version 1) cntrain checkpoint")
    if "optimizer" in obj and "ensemble" in obj:  # a trainer's
        task = obj.get("task")
        try:
            meta = {"kind": task.get("kind") if isinstance(task, dict) else None, "holds": "trainer",
                    # version-1 files before these settings existed: Eq. 1, no exploration noise
                    "config": {"distance": "l1", "explore_sigma": 0.0, "explore_samples": 1, **obj["config"]},
                    "ensemble": obj["ensemble"], "state": obj["state"], "rng": obj["rng"],
                    "inference": obj["inference"], "chosen": obj.get("chosen"), "task": task}
        except (KeyError, TypeError) as exc:
            raise _fail(p, f"is an old trainer checkpoint with a missing part ({exc})") from None
        write_checkpoint(new, meta, {"optimizer": obj["optimizer"]})
        return "trainer"
    extra = {k: v for k, v in obj.items() if k not in ("format", "version", "inference")}
    net = obj.get("inference")
    if not isinstance(net, nn.Module):
        raise _fail(p, "holds no inference network")
    save_network(new, net, **extra)
    return "network"
