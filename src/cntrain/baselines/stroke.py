"""Hand-designed stroke controller for the drum task (the classical, model-based baseline).

Same interface as a CNT network (:data:`cntrain.tasks.drum.Policy`): window input
``x: [B, 32]`` -> 40 commands, and like the network it sees only the state at the window
start and the 10 ms target bins (targets at the bin centres).  It uses the *nominal* plant
model twice:

* an impact-time table ``T(phi, omega, U)``: ms until the stick reaches the head when
  commanded ``-U`` from state ``(phi, omega)`` (:func:`impact_table`, by simulating the
  nominal plant once on a grid);
* a forward prediction of its own commands, 5 ms slot by slot.

At every slot the controller looks at the next target not yet struck, ``c`` ms ahead. If
even the fastest down stroke started one slot later would land after ``c``, it strikes
now, with the ``U`` whose table time is closest to ``c`` (inverting the nominal dynamics;
re-chosen every slot, so the stroke is corrected on the way down).  Otherwise it lifts to
(or holds at) the preparation height with a proportional command.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import Tensor

from ..tasks.drum_plant import DrumConfig, PlantParams, StickState, plant_step, simulate

__all__ = ["StrokeController", "StrokeSettings", "impact_table"]


@dataclass(frozen=True)
class StrokeSettings:
    """Tuning of the scripted controller (ours)."""

    prep_height: float = 0.5
    """Height (rad) the stick waits at before a down stroke."""
    gain: float = 60.0
    """Proportional lift gain (rad/s per rad)."""
    phi_points: int = 41
    """Grid points of the impact table in phi (0 .. phi_max)."""
    omega_points: int = 31
    """Grid points in omega (-command_scale .. command_scale)."""
    speeds: tuple[float, ...] = tuple(float(u) for u in range(3, 31))
    """Down-stroke command magnitudes U (rad/s) the controller chooses from."""
    horizon_ms: int = 300
    """Longest stroke in the table; longer counts as never."""


def _nominal(cfg: DrumConfig) -> PlantParams:
    return dataclasses.replace(cfg.plant, delay_ms=0)


@functools.lru_cache(maxsize=4)
def impact_table(cfg: DrumConfig, settings: StrokeSettings) -> Tensor:
    """``[phi_points, omega_points, len(speeds)]``: time (ms) of the first contact under the
    nominal plant with the command ``-U`` held from each grid state at time 0 (the plant step
    it happens in; ``inf`` if none within the horizon)."""
    phi = torch.linspace(0.0, cfg.phi_max, settings.phi_points)
    omega = torch.linspace(-cfg.command_scale, cfg.command_scale, settings.omega_points)
    u = -torch.tensor(settings.speeds)
    grid = torch.stack(torch.meshgrid(phi, omega, u, indexing="ij"), -1).reshape(-1, 3)
    state = StickState(grid[:, 0], grid[:, 1], torch.zeros(len(grid), 0))
    trace = simulate(state, grid[:, 2:3].expand(-1, settings.horizon_ms), cfg, _nominal(cfg))
    contact = trace.phi == 0
    first = torch.where(contact.any(-1), contact.float().argmax(-1).float(), float("inf"))
    return first.view(settings.phi_points, settings.omega_points, len(settings.speeds))


class StrokeController:
    """The scripted policy: ``controller(x: [B, 32]) -> [B, 40]`` commands (rad/s)."""

    def __init__(self, cfg: DrumConfig, settings: StrokeSettings | None = None) -> None:
        self.cfg, self.settings = cfg, settings or StrokeSettings()
        self.table = impact_table(cfg, self.settings)
        self.speeds = torch.tensor(self.settings.speeds)
        self.nominal = _nominal(cfg)

    def _impact_ms(self, phi: Tensor, omega: Tensor) -> Tensor:
        """Bilinear look-up: ``phi, omega: [B] -> [B, len(speeds)]`` ms to contact."""
        s, cfg = self.settings, self.cfg
        fp = (phi / cfg.phi_max).clamp(0, 1) * (s.phi_points - 1)
        fo = ((omega / cfg.command_scale).clamp(-1, 1) + 1) / 2 * (s.omega_points - 1)
        i0 = fp.floor().long().clamp(max=s.phi_points - 2)
        j0 = fo.floor().long().clamp(max=s.omega_points - 2)
        wp, wo = (fp - i0).unsqueeze(-1), (fo - j0).unsqueeze(-1)
        t = self.table
        return ((1 - wp) * (1 - wo) * t[i0, j0] + wp * (1 - wo) * t[i0 + 1, j0]
                + (1 - wp) * wo * t[i0, j0 + 1] + wp * wo * t[i0 + 1, j0 + 1])

    @torch.no_grad()
    def __call__(self, x: Tensor) -> Tensor:
        """Commands ``[B, 40]`` for the windows ``x: [B, 32]``: the compiled kernel
        (:func:`_controller_kernel`, the same float32 steps row by row) for CPU float32
        inputs, :meth:`reference` otherwise."""
        if x.device.type != "cpu" or x.dtype != torch.float32:
            return self.reference(x)
        cfg, s, p, f32 = self.cfg, self.settings, self.nominal, np.float32
        dt = cfg.dt_ms / 1000.0
        commands = torch.empty(x.shape[0], cfg.n_commands)
        _controller_kernel(
            x.detach().contiguous().numpy(), self.table.numpy(), self.speeds.numpy(),
            cfg.n_bins + cfg.n_lookahead_bins, cfg.bin_ms, cfg.hold_ms, f32(cfg.phi_max),
            f32(cfg.command_scale), f32(s.prep_height), f32(s.gain), f32(dt / p.tau_s), f32(dt),
            f32(cfg.min_onset_speed), f32(p.restitution), f32(p.u_max), commands.numpy())
        return commands

    @torch.no_grad()
    def reference(self, x: Tensor) -> Tensor:
        """The controller as batched torch operations, slot by slot (the reference)."""
        cfg, s = self.cfg, self.settings
        b = x.shape[0]
        bins = x[:, 2 : 2 + cfg.n_bins + cfg.n_lookahead_bins] > 0.5  # [B, 30]
        centres = torch.arange(bins.shape[1], dtype=torch.float32) * cfg.bin_ms + (cfg.bin_ms - 1) / 2
        pending = bins.clone()
        rows = torch.arange(b)
        state = StickState(x[:, 0] * cfg.phi_max, x[:, 1] * cfg.command_scale, torch.zeros(b, 0))
        commands = torch.zeros(b, cfg.n_commands)
        for j in range(cfg.n_commands):
            now = float(j * cfg.hold_ms)
            ahead = torch.where(pending & (centres > now), centres, float("inf"))
            aim = ahead.argmin(-1)  # the next target not yet struck
            c = ahead[rows, aim] - now  # ms to it (inf: none)
            t_u = self._impact_ms(state.phi, state.omega)  # [B, U]
            strike = torch.isfinite(c) & (t_u[:, -1] + cfg.hold_ms > c)
            pick = (t_u - c.unsqueeze(-1).clamp(max=1e4)).abs().argmin(-1)
            lift = (s.gain * (s.prep_height - state.phi)).clamp(-cfg.command_scale, cfg.command_scale)
            u = torch.where(strike, -self.speeds[pick], lift)
            commands[:, j] = u
            trace = simulate(state, u.unsqueeze(-1).expand(b, cfg.hold_ms), cfg, self.nominal)
            state = trace.state
            struck = strike & trace.onsets.any(-1)
            pending[rows[struck], aim[struck]] = False
        return commands


@numba.njit(cache=True, nogil=True)
def _controller_kernel(x: np.ndarray, table: np.ndarray, speeds: np.ndarray, n_bins: int, bin_ms: int,
                       hold_ms: int, phi_max: np.float32, command_scale: np.float32, prep_height: np.float32,
                       gain: np.float32, a: np.float32, dt: np.float32, min_speed: np.float32,
                       restitution: np.float32, u_max: np.float32, commands: np.ndarray) -> None:
    """:meth:`StrokeController.reference`, row by row, with the same float32 operations in
    the same order (the plant step is :func:`cntrain.tasks.drum_plant.plant_step`).

    ``x: [B, 32]``, ``table: [P, O, U]``, ``speeds: [U]`` -> writes ``commands: [B, 40]``.
    As in torch, an arg-min takes the first minimum and a NaN (a zero weight times an
    ``inf`` table entry) counts as the minimum."""
    zero, one, two, inf = np.float32(0.0), np.float32(1.0), np.float32(2.0), np.float32(np.inf)
    n_phi, n_omega, n_u = table.shape
    half_bin = np.float32((bin_ms - 1) / 2)
    t_u = np.empty(n_u, dtype=np.float32)
    for r in range(x.shape[0]):
        pending = x[r, 2 : 2 + n_bins] > np.float32(0.5)  # targets not yet struck
        phi, omega = x[r, 0] * phi_max, x[r, 1] * command_scale
        for j in range(commands.shape[1]):
            now = np.float32(j * hold_ms)
            aim, c = 0, inf  # the next target not yet struck and the ms to it
            for k in range(n_bins):
                centre = np.float32(k * bin_ms) + half_bin
                if pending[k] and centre > now and centre < c:
                    aim, c = k, centre
            c = c - now
            # bilinear look-up of the ms to contact for every speed (StrokeController._impact_ms)
            fp = min(max(phi / phi_max, zero), one) * np.float32(n_phi - 1)
            fo = (min(max(omega / command_scale, -one), one) + one) / two * np.float32(n_omega - 1)
            i0, j0 = min(int(np.floor(fp)), n_phi - 2), min(int(np.floor(fo)), n_omega - 2)
            wp, wo = fp - np.float32(i0), fo - np.float32(j0)
            for k in range(n_u):
                t_u[k] = ((one - wp) * (one - wo) * table[i0, j0, k] + wp * (one - wo) * table[i0 + 1, j0, k]
                          + (one - wp) * wo * table[i0, j0 + 1, k] + wp * wo * table[i0 + 1, j0 + 1, k])
            strike = np.isfinite(c) and t_u[n_u - 1] + np.float32(hold_ms) > c
            if strike:
                goal = min(c, np.float32(1e4))
                pick, best = 0, abs(t_u[0] - goal)
                for k in range(1, n_u):
                    d = abs(t_u[k] - goal)
                    if not np.isnan(best) and (np.isnan(d) or d < best):
                        pick, best = k, d
                u = -speeds[pick]
            else:
                u = min(max(gain * (prep_height - phi), -command_scale), command_scale)
            commands[r, j] = u
            u = min(max(u, -u_max), u_max)
            phi = max(phi, zero)
            sounded = False
            for _ in range(hold_ms):  # the nominal plant
                phi, omega, loud = plant_step(phi, omega, u, a, dt, phi_max, min_speed, restitution)
                sounded = sounded or bool(loud > zero)
            if strike and sounded:
                pending[aim] = False
