"""A plain multi-layer perceptron (DETR's MLP), used by every regression head."""

from __future__ import annotations

from torch import Tensor, nn


class MLP(nn.Module):
    """`num_layers` Linear layers, `activation` between them (none after the last)."""

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, num_layers: int,
                 activation: type[nn.Module] = nn.ReLU):
        super().__init__()
        dims = [in_dim] + [hidden_dim] * (num_layers - 1) + [out_dim]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.act = activation()

    @property
    def last(self) -> nn.Linear:
        return self.layers[-1]

    def zero_last(self) -> None:
        """Make the MLP output exactly 0 at initialization (regression deltas start at zero)."""
        nn.init.zeros_(self.last.weight)
        nn.init.zeros_(self.last.bias)

    def forward(self, x: Tensor) -> Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = self.act(x)
        return x
