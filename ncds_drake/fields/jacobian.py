"""Autograd Jacobians of batched fields (the realized ∂f/∂x the audit checks)."""

import torch


def jacobian_of(field, x: torch.Tensor) -> torch.Tensor:
    """Row-by-row autograd Jacobian (B, D, D) of a batched field whose rows are independent."""
    x = x.detach().requires_grad_(True)
    with torch.enable_grad():
        y = field(x)
        rows = [torch.autograd.grad(y[:, i].sum(), x, retain_graph=i < y.shape[1] - 1)[0]
                for i in range(y.shape[1])]
    return torch.stack(rows, dim=1)
