"""The torch modules behind the estimators (private).

Plain :class:`torch.nn.Module` subclasses, float32, built by the estimators
inside ``fit``; nothing here validates its arguments (the estimators do).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ACTIVATIONS", "MLP", "LSTMNet", "LSTMStep", "MaskedMSELoss", "ModeOnce"]

# activation name -> module class; the numpy steppers implement the same names.
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "identity": nn.Identity,
    "relu": nn.ReLU,
    "sigmoid": nn.Sigmoid,
    "tanh": nn.Tanh,
}


class ModeOnce(nn.Module):
    """A module whose ``train(mode)`` is free when the mode is already ``mode``.

    skorch switches the module's mode on every batch, and ``nn.Module.train``
    walks every submodule; these modules only ever switch as a whole.
    """

    def train(self, mode: bool = True):
        if self.training is mode:
            return self
        return super().train(mode)


class MLP(ModeOnce):
    """``n_layers`` hidden ``Linear -> activation [-> Dropout]`` blocks, then a linear head."""

    def __init__(
        self,
        n_in: int,
        n_out: int,
        n_layers: int,
        n_units: int,
        activation: str = "relu",
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = n_in
        for _ in range(n_layers):
            layers += [nn.Linear(width, n_units), ACTIVATIONS[activation]()]
            if dropout > 0:
                layers.append(nn.Dropout(dropout))
            width = n_units
        layers.append(nn.Linear(width, n_out))
        self.layers = nn.Sequential(*layers)

    def forward(self, X: torch.Tensor) -> torch.Tensor:
        return self.layers(X)

    def linears(self) -> list[nn.Linear]:
        """The Linear layers in order (hidden ones, then the head)."""
        return [m for m in self.layers if isinstance(m, nn.Linear)]


class LSTMNet(ModeOnce):
    """A stacked causal LSTM (batch first) with a linear head on every time step."""

    def __init__(
        self, n_in: int, n_out: int, n_layers: int, n_units: int, dropout: float = 0.0
    ) -> None:
        super().__init__()
        self.lstm = nn.LSTM(
            n_in,
            n_units,
            num_layers=n_layers,
            batch_first=True,
            dropout=dropout if n_layers > 1 else 0.0,
        )
        self.head = nn.Linear(n_units, n_out)

    def forward(self, X: torch.Tensor) -> torch.Tensor:
        # X: (batch, time, features) -> (batch, time, outputs), zero initial state.
        out, _ = self.lstm(X)
        return self.head(out)


class LSTMStep(nn.Module):
    """One time step of an :class:`LSTMNet` with explicit state, for ONNX export."""

    def __init__(self, net: LSTMNet) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        # x: (batch, features); h, c: (n_layers, batch, n_units).
        out, (h_next, c_next) = self.net.lstm(x.unsqueeze(1), (h, c))
        return self.net.head(out[:, 0]), h_next, c_next


class MaskedMSELoss(nn.Module):
    """Mean squared error over the finite targets; NaN targets carry no loss.

    The LSTM marks the burn-in rows of a training window with NaN targets:
    they warm the state up but are not scored.
    """

    def forward(self, y_pred: torch.Tensor, y_true: torch.Tensor) -> torch.Tensor:
        mask = ~torch.isnan(y_true)
        diff = torch.where(mask, y_pred - torch.nan_to_num(y_true), 0.0)
        return diff.square().sum() / mask.sum().clamp_min(1)
