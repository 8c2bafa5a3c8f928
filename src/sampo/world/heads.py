"""Task heads of paper section III-F, trained only when their labels exist.

- reward head ``R_psi(z_{t+1}^{1:S})`` (eq. 27), dense reward of the transition t -> t+1;
- success / progress head ``S_psi(z_{t+1}^{1:S})``, a logit;
- proprioception head ``Q_chi(z_{t+1}^{1:S}, h_{t+1}, a_t)``, the next proprioceptive state.

They read the finest scale ``z^S = f^0``, which holds every coarser scale (eq. 3), through a small
convolutional encoder. Their losses do not reach the planner (its state is detached), so the
visual prediction objective is unaffected by the heads.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.world.config import WorldModelConfig


class LatentEncoder(nn.Module):
    """``(..., C, H, W) -> (..., hidden)``: strided convolutions down to 2x2, then an MLP."""

    def __init__(self, channels: int, side: int, hidden: int) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.Conv2d(channels, hidden // 2, 3, padding=1), nn.SiLU()]
        width = hidden // 2
        while side > 2:
            layers += [nn.Conv2d(width, hidden, 3, stride=2, padding=1), nn.SiLU()]
            width, side = hidden, (side + 1) // 2
        self.conv = nn.Sequential(*layers)
        self.fc = nn.Linear(width * side * side, hidden)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        lead = z.shape[:-3]
        y = self.conv(z.reshape(-1, *z.shape[-3:]).float()).flatten(1)
        return F.silu(self.fc(y)).reshape(*lead, -1)


class ScalarHead(nn.Module):
    """Reward or success logit from the next latent pyramid."""

    def __init__(self, cfg: WorldModelConfig) -> None:
        super().__init__()
        hid = cfg.head_hidden
        self.enc = LatentEncoder(cfg.latent_channels, cfg.scales[-1], hid)
        self.out = nn.Sequential(nn.Linear(hid, hid), nn.SiLU(), nn.Linear(hid, 1))

    def forward(self, z_next: list[torch.Tensor]) -> torch.Tensor:  # [(..., C, H_s, W_s)] -> (...)
        return self.out(self.enc(z_next[-1])).squeeze(-1)


class ProprioHead(nn.Module):
    """``Q_chi``: next proprioceptive state from ``z_{t+1}``, the mean planner state and ā_t."""

    def __init__(self, cfg: WorldModelConfig) -> None:
        super().__init__()
        hid = cfg.head_hidden
        self.enc = LatentEncoder(cfg.latent_channels, cfg.scales[-1], hid)
        extra = cfg.planner_dim + (cfg.action_dim if cfg.action_conditioned else 0)
        self.out = nn.Sequential(
            nn.Linear(hid + extra, hid), nn.SiLU(), nn.Linear(hid, cfg.proprio_dim)
        )

    def forward(
        self, z_next: list[torch.Tensor], states: list[torch.Tensor], action: torch.Tensor | None
    ) -> torch.Tensor:
        h = torch.stack(states).mean(0).detach().float()  # (..., D)
        feats = [self.enc(z_next[-1]), h]
        if action is not None:
            feats.append(action.float())
        return self.out(torch.cat(feats, dim=-1))


class TaskHeads(nn.Module):
    def __init__(self, cfg: WorldModelConfig) -> None:
        super().__init__()
        self.reward = ScalarHead(cfg) if cfg.reward_head else None
        self.success = ScalarHead(cfg) if cfg.success_head else None
        self.proprio = ProprioHead(cfg) if cfg.proprio_dim > 0 else None
