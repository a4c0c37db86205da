"""Per-token MLP: the feature-list (MADQN) and grid-MLP encoders."""

from __future__ import annotations

from torch import Tensor, nn

__all__ = ["TokenMLP"]


class TokenMLP(nn.Module):
    r"""An MLP applied to every token with shared weights.

    The encoder of the paper's MADQN baselines: over each CAV's feature-list row
    (its own motion features and the whole matrix N), or over its flattened grid.

    Args:
        in_dim: values per token; ``None`` (default) infers it from the first input (a lazy
            first layer, as PyG's ``-1``), so the same config fits any env's widths.
        hidden_dims: widths of the hidden layers (default ``(256,)``).
        out_dim: output width (default ``128``).
        activation: module put after every layer, the last included (default ``nn.ReLU()``).

    Shapes:
        - **input:** tokens ``(B, T, in_dim)``, mask ``(B, T)``
        - **output:** ``(B, T, out_dim)``, zero on absent tokens
    """

    def __init__(self, in_dim: int | None = None, hidden_dims: tuple[int, ...] | list[int] = (256,), out_dim: int = 128,
                 activation: nn.Module | None = None) -> None:
        super().__init__()
        if (in_dim is not None and in_dim < 1) or out_dim < 1 or any(h < 1 for h in hidden_dims):
            raise ValueError("in_dim, hidden_dims and out_dim must be positive")
        self.in_dim, self.out_dim = in_dim, out_dim
        activation = activation if activation is not None else nn.ReLU()
        layers: list[nn.Module] = []
        for a, b in zip([in_dim, *hidden_dims], [*hidden_dims, out_dim]):
            layers += [nn.Linear(a, b) if a is not None else nn.LazyLinear(b), activation]
        self.net = nn.Sequential(*layers)

    def forward(self, tokens: Tensor, mask: Tensor) -> Tensor:
        if self.in_dim is None:
            self.in_dim = tokens.shape[-1]  # the lazy first layer takes this width now
        if tokens.shape[-1] != self.in_dim:
            raise ValueError(f"TokenMLP(in_dim={self.in_dim}) got tokens of {tokens.shape[-1]} values")
        return self.net(tokens) * mask.unsqueeze(-1).to(tokens.dtype)
