"""Q heads: per-CAV embeddings in, Q-values for every action out."""

from __future__ import annotations

from torch import Tensor, nn

__all__ = ["DuelingHead"]


class DuelingHead(nn.Module):
    r"""The dueling architecture (Wang et al., 2016): a value and an advantage stream.

    :math:`Q(s, a) = V(s) + A(s, a) - \frac{1}{|\mathcal{A}|} \sum_{a'} A(s, a')`, for every CAV on
    its own embedding. Select it in a recipe as ``QNetwork``'s ``head``.

    Args:
        hidden: widths of each stream's hidden layers (default ``(256,)``).
        n_actions: actions per CAV (default ``9``; ``QNetwork`` checks it matches its own).

    Shapes:
        - **input:** ``(B, C, D)`` (``D`` inferred from the first input)
        - **output:** ``(B, C, n_actions)``
    """

    def __init__(self, hidden: tuple[int, ...] | list[int] = (256,), n_actions: int = 9) -> None:
        super().__init__()
        if n_actions < 1 or any(h < 1 for h in hidden):
            raise ValueError("hidden widths and n_actions must be positive")
        self.n_actions = n_actions

        def stream(out: int) -> nn.Sequential:
            widths = [*hidden, out]
            layers: list[nn.Module] = [nn.LazyLinear(widths[0])]  # the input width: the fused embedding's
            for a, b in zip(widths, widths[1:]):
                layers += [nn.ReLU(), nn.Linear(a, b)]
            return nn.Sequential(*layers)

        self.value, self.advantage = stream(1), stream(n_actions)

    def forward(self, x: Tensor) -> Tensor:
        advantage = self.advantage(x)
        return self.value(x) + advantage - advantage.mean(-1, keepdim=True)
