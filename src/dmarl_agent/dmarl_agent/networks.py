"""Actor (one per agent, not shared) and the shared critic with one value head per agent."""

from typing import TypeVar

import torch
from torch import nn

from dmarl_core.actions import NUM_ACTIONS

from .features import ObsLayout

MASKED_LOGIT = -1e8


LayerT = TypeVar("LayerT", bound=nn.Module)


def _init(layer: LayerT, gain: float = 2**0.5) -> LayerT:
    if isinstance(layer, (nn.Linear, nn.Conv2d)):
        nn.init.orthogonal_(layer.weight, gain)
        if layer.bias is not None:
            nn.init.zeros_(layer.bias)
    return layer


class Actor(nn.Module):
    """pi_k(a | o_k): an MLP over the centred layout, or a small strided CNN over the plain one."""

    def __init__(self, layout: ObsLayout, height: int, width: int, hidden: int = 128):
        super().__init__()
        self.layout, self.height, self.width = layout, height, width
        self.body: nn.Module
        self.head: nn.Module
        if layout.kind == "plain":
            self.body = nn.Sequential(
                _init(nn.Conv2d(3, 16, 5, stride=2, padding=2)), nn.ReLU(),
                _init(nn.Conv2d(16, 32, 3, stride=2, padding=1)), nn.ReLU(),
                _init(nn.Conv2d(32, 32, 3, stride=2, padding=1)), nn.ReLU(),
                nn.Flatten(),
            )
            with torch.no_grad():
                flat = self.body(torch.zeros(1, 3, height, width)).shape[1]
            self.head = nn.Sequential(
                _init(nn.Linear(flat, hidden)), nn.ReLU(), _init(nn.Linear(hidden, NUM_ACTIONS), 0.01)
            )
        else:
            self.body = nn.Sequential(
                _init(nn.Linear(layout.actor_dim(height, width), hidden)), nn.ReLU(),
                _init(nn.Linear(hidden, hidden)), nn.ReLU(),
            )
            self.head = _init(nn.Linear(hidden, NUM_ACTIONS), 0.01)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Logits (M, 10); actions where mask is False get MASKED_LOGIT."""
        if self.layout.kind == "plain":
            x = x.view(-1, 3, self.height, self.width)
        logits = self.head(self.body(x))
        if mask is not None:
            logits = torch.where(mask, logits, torch.full_like(logits, MASKED_LOGIT))
        return logits


class Critic(nn.Module):
    """V(s): the global state -> one (normalised) value per agent."""

    def __init__(self, state_dim: int, num_agents: int, hidden: int = 128):
        super().__init__()
        self.net = nn.Sequential(
            _init(nn.Linear(state_dim, hidden)), nn.ReLU(),
            _init(nn.Linear(hidden, hidden)), nn.ReLU(),
            _init(nn.Linear(hidden, num_agents), 1.0),
        )

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state)
