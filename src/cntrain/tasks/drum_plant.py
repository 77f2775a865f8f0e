"""The drumstick plant (paper Section 4.4; the plant itself is **our** choice).

The paper's Section 4.4 does not describe its robot, so this 1-DoF stick is our own
documented model (spec: ``shared/reference/drum.md``), simulated at 1 ms:

* state: stick angle ``phi`` (rad, 0 = on the drum head, positive = raised) and angular
  velocity ``omega`` (rad/s);
* command ``u``: a motor velocity command held for 5 ms, limited to ``[-u_max, u_max]``;
* motor velocity loop, first order, semi-implicit Euler:
  ``omega += dt (u - omega) / tau``, then ``phi += dt omega``;
* upper stop: ``phi > phi_max`` -> ``phi = phi_max``, ``omega = min(omega, 0)``;
* contact: ``phi < 0`` with ``omega < 0`` -> ``phi = 0``, impact speed ``v = -omega``,
  an **onset** (loudness ``v``) at that millisecond if ``v >= min_onset_speed``, and a
  rebound ``omega = e v`` (slower contacts rebound silently).

Every constant lives in :class:`DrumConfig`; :class:`PlantParams` holds the physical ones
that the "real world" stand-in perturbs.  All functions are batched over ``M`` sticks
(``M = N * B`` in the critic).

Two implementations of the same 1 ms step: :func:`simulate_loop`, the reference (a
Python loop of batched torch operations, one iteration per ms, differentiable in ``phi``
and ``omega`` between events), and a compiled kernel (numba, already a dependency of
librosa) that runs the same float32 arithmetic stick by stick.  :func:`simulate` takes
the kernel whenever it can (CPU float32 tensors, no gradient wanted) and the loop
otherwise; they agree to float32 rounding (tested on random commands with contacts,
rebounds, the upper stop and a delay).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import Tensor

__all__ = ["DrumConfig", "PlantParams", "StickState", "Trace", "commands_to_ms", "simulate", "simulate_loop",
           "plant_step"]


@dataclass(frozen=True)
class PlantParams:
    """Physical constants of the stick (the ones the real-world stand-in perturbs)."""

    tau_s: float = 0.020
    """Time constant of the motor velocity loop (s)."""
    restitution: float = 0.6
    """Rebound speed / impact speed."""
    u_max: float = 30.0
    """Command limit (rad/s): commands are clipped to [-u_max, u_max]."""
    delay_ms: int = 0
    """Actuation delay (ms): the command reaches the motor this many ms late."""


@dataclass(frozen=True)
class DrumConfig:
    """Every constant of the drum task (our choices where the paper is silent)."""

    plant: PlantParams = dataclasses.field(default_factory=PlantParams)
    """Nominal plant: the one training and the scripted controller's model use."""
    phi_max: float = 1.0
    """Upper stop (rad)."""
    min_onset_speed: float = 3.0
    """Slowest impact (rad/s) that sounds (an onset)."""
    dt_ms: int = 1
    """Simulation step (ms)."""
    hold_ms: int = 5
    """Each command is held this long."""
    window_ms: int = 200
    """Network query interval (paper: 200 ms)."""
    lookahead_ms: int = 100
    """Look-ahead of the network input into the next window."""
    bin_ms: int = 10
    """Onset bins of the input and of the strict metric (paper: 10 ms)."""
    command_scale: float = 30.0
    """Network outputs are ``command_scale * tanh(h)`` (rad/s)."""
    sigma_ms: float = 3.0
    """Width of the Gaussian bump per onset in the training critic's onset trains."""
    min_ioi_ms: int = 60
    """Shortest inter-onset interval of the test rhythms (the plant plays it: tested)."""

    @property
    def n_commands(self) -> int:
        """Commands per window (40)."""
        return self.window_ms // self.hold_ms

    @property
    def n_bins(self) -> int:
        """Target bins of one window (20)."""
        return self.window_ms // self.bin_ms

    @property
    def n_lookahead_bins(self) -> int:
        """Target bins of the look-ahead (10)."""
        return self.lookahead_ms // self.bin_ms

    @property
    def n_inputs(self) -> int:
        """Network inputs: phi / phi_max, omega / command_scale, window bins, look-ahead bins (32)."""
        return 2 + self.n_bins + self.n_lookahead_bins


@dataclass
class StickState:
    """Batched plant state: ``phi, omega: [M]``; ``pending: [M, delay_ms]`` commands
    already sent but not yet at the motor (empty without delay)."""

    phi: Tensor
    omega: Tensor
    pending: Tensor

    @staticmethod
    def rest(m: int, phi: float = 0.0, delay_ms: int = 0) -> StickState:
        """``m`` sticks at rest at angle ``phi``, nothing pending."""
        return StickState(torch.full((m,), float(phi)), torch.zeros(m), torch.zeros(m, delay_ms))


@dataclass
class Trace:
    """One simulated stretch: ``phi, omega, loudness: [M, T]`` (after each ms;
    ``loudness > 0`` exactly at onsets) and the final ``state``."""

    phi: Tensor
    omega: Tensor
    loudness: Tensor
    state: StickState

    @property
    def onsets(self) -> Tensor:
        """``[M, T]`` bool: an onset in that millisecond."""
        return self.loudness > 0


def commands_to_ms(u: Tensor, cfg: DrumConfig) -> Tensor:
    """Hold each command for ``hold_ms``: ``u: [M, K] -> [M, K * hold_ms / dt_ms]``."""
    return u.repeat_interleave(cfg.hold_ms // cfg.dt_ms, dim=-1)


def _applied(state: StickState, u_ms: Tensor, p: PlantParams) -> Tensor:
    """The commands the motor sees, ``[M, delay_ms + T]``: the pending ones first, all clipped."""
    d = p.delay_ms
    if state.pending.shape[-1] != d:
        raise ValueError(f"state holds {state.pending.shape[-1]} pending commands, the plant delays {d} ms")
    applied = torch.cat([state.pending, u_ms], dim=-1) if d else u_ms
    return applied.clamp(-p.u_max, p.u_max)


def _final(state: StickState, applied: Tensor, phi: Tensor, omega: Tensor, steps: int,
           p: PlantParams) -> StickState:
    """The state after ``steps`` ms: the last ``delay_ms`` applied commands stay pending."""
    pending = applied[:, steps:] if p.delay_ms else state.pending
    return StickState(phi, omega, pending.clone())


def simulate(state: StickState, u_ms: Tensor, cfg: DrumConfig, params: PlantParams | None = None) -> Trace:
    """Run the plant over ``u_ms: [M, T]`` (one command per ms, e.g. from
    :func:`commands_to_ms`) from ``state`` (not modified).  With ``params.delay_ms = d``
    the motor sees ``state.pending`` first, and the last ``d`` commands stay pending.

    Uses the compiled kernel for CPU float32 tensors when no gradient is wanted, else
    :func:`simulate_loop` (same step, same results to float32 rounding)."""
    tensors = (state.phi, state.omega, state.pending, u_ms)
    wants_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    if wants_grad or any(t.device.type != "cpu" or t.dtype != torch.float32 for t in tensors):
        return simulate_loop(state, u_ms, cfg, params)
    p = params or cfg.plant
    applied = _applied(state, u_ms, p)  # [M, d + T]
    m, steps = u_ms.shape
    phis, omegas, louds = torch.empty(m, steps), torch.empty(m, steps), torch.empty(m, steps)
    f32 = np.float32
    _plant_kernel(_array(state.phi), _array(state.omega), _array(applied),
                  f32(cfg.dt_ms / 1000.0 / p.tau_s), f32(cfg.dt_ms / 1000.0), f32(cfg.phi_max),
                  f32(cfg.min_onset_speed), f32(p.restitution), phis.numpy(), omegas.numpy(), louds.numpy())
    if steps:
        phi, omega = phis[:, -1].clone(), omegas[:, -1].clone()
    else:
        phi, omega = state.phi.clamp(min=0.0), state.omega.clone()
    return Trace(phis, omegas, louds, _final(state, applied, phi, omega, steps, p))


def _array(t: Tensor) -> np.ndarray:
    """A contiguous numpy view (or copy) of a CPU tensor, for the kernel."""
    return t.detach().contiguous().numpy()


@numba.njit(cache=True, nogil=True)
def _plant_kernel(phi0: np.ndarray, omega0: np.ndarray, applied: np.ndarray, a: np.float32, dt: np.float32,
                  phi_max: np.float32, min_speed: np.float32, restitution: np.float32, phis: np.ndarray,
                  omegas: np.ndarray, louds: np.ndarray) -> None:
    """The 1 ms step of :func:`simulate_loop`, stick by stick, in float32 (spec: plant).

    ``phi0, omega0: [M]``; ``applied: [M, T]`` clipped commands as the motor sees them;
    writes ``phis, omegas, louds: [M, T]`` (the state after each ms, loudness at onsets)."""
    zero = np.float32(0.0)
    m, steps = phis.shape
    for i in range(m):
        phi = max(phi0[i], zero)  # phi >= 0: below 0 means contact
        omega = omega0[i]
        for t in range(steps):
            phi, omega, louds[i, t] = plant_step(phi, omega, applied[i, t], a, dt, phi_max, min_speed,
                                                 restitution)
            phis[i, t] = phi
            omegas[i, t] = omega


@numba.njit(cache=True, nogil=True)
def plant_step(phi: np.float32, omega: np.float32, u: np.float32, a: np.float32, dt: np.float32,
               phi_max: np.float32, min_speed: np.float32, restitution: np.float32
               ) -> tuple[np.float32, np.float32, np.float32]:
    """One 1 ms step of one stick in float32, for compiled kernels (the plant's and the
    stroke controller's): ``(phi, omega, u) -> (phi', omega', loudness)``, loudness > 0
    only at an onset; ``a = dt / tau``, ``u`` already clipped."""
    zero = np.float32(0.0)
    omega = omega + a * (u - omega)  # motor velocity loop
    phi = phi + dt * omega  # semi-implicit Euler
    if phi > phi_max:  # upper stop
        phi = phi_max
        omega = min(omega, zero)
    loud = zero
    if phi < zero:  # contact, only reachable moving down
        v = -omega
        if v >= min_speed:
            loud = v
        omega = restitution * v
        phi = zero
    return phi, omega, loud


def simulate_loop(state: StickState, u_ms: Tensor, cfg: DrumConfig,
                  params: PlantParams | None = None) -> Trace:
    """The reference implementation of :func:`simulate`: a loop over the ms, each a few
    batched torch operations on all ``M`` sticks (any device and dtype; differentiable
    in the state between events)."""
    p = params or cfg.plant
    applied = _applied(state, u_ms, p)
    dt = cfg.dt_ms / 1000.0
    a = dt / p.tau_s
    m, steps = u_ms.shape
    phi, omega = state.phi.clamp(min=0.0), state.omega.clone()  # phi >= 0: below 0 means contact
    phis, omegas = torch.empty(m, steps), torch.empty(m, steps)
    louds = torch.zeros(m, steps)
    for t in range(steps):
        omega.lerp_(applied[:, t], a)
        phi.add_(omega, alpha=dt)
        top = phi > cfg.phi_max
        if top.any():
            phi.clamp_(max=cfg.phi_max)
            omega = torch.where(top, omega.clamp(max=0.0), omega)
        hit = phi < 0  # only reachable moving down (omega < 0)
        if hit.any():
            v = torch.where(hit, -omega, 0.0)
            louds[:, t] = torch.where(v >= cfg.min_onset_speed, v, 0.0)
            omega = torch.where(hit, p.restitution * v, omega)
            phi.clamp_(min=0.0)
        phis[:, t] = phi
        omegas[:, t] = omega
    return Trace(phis, omegas, louds, _final(state, applied, phi, omega, steps, p))
