"""torch.export + AOTInductor: a traceable field module compiled into one ``.pt2`` package.

Two choices make a single query quick (``benchmarks/bench_export.py``):

- matrix products become loops that Inductor fuses with everything around them
  (:class:`SmallProducts`); left as BLAS calls, each small product of a batch-1 query is a
  call through ATen's dispatcher (the benchmark times both);
- the kernels run on one thread (``cpp.threads = 1``): a real-time controller owns its
  thread, and at batch 1 there is nothing to share out.

The input is one state, shape (1, D): what a controller asks for each period. (A dynamic
batch does not trace here: ``torch.func.jvp``, which the latent skills' push-forward needs,
fails on symbolic sizes in torch 2.13.)
"""

import contextlib

import torch
import torch.nn.functional as F
from torch import nn
from torch.overrides import TorchFunctionMode

MATMULS = (torch.matmul, torch.Tensor.matmul, torch.Tensor.__matmul__, torch.mm, torch.bmm)


def product(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b for (…, m, n) @ (…, n, p) as a broadcast multiply and a sum over n."""
    return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(-2)


class SmallProducts(TorchFunctionMode):
    """While tracing, every matrix product of batched operands (``@``, ``matmul``, ``mm``,
    ``bmm``, ``F.linear``) becomes :func:`product`. It acts on the Python calls, before
    ``torch.func.jvp`` sees them, so tangents are products of the same kind (re-decomposing an
    exported program that holds a JVP gave wrong tangents in torch 2.13)."""

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func is F.linear and args and args[0].dim() >= 2:
            x, weight, bias = (list(args) + [kwargs.get("weight"), kwargs.get("bias")])[:3]
            out = product(x, weight.T)
            return out if bias is None else out + bias
        if func in MATMULS and not kwargs and all(isinstance(t, torch.Tensor) and t.dim() >= 2 for t in args):
            return product(*args)
        return func(*args, **kwargs)


def compile_package(module: nn.Module, dim: int, package_path, metadata: dict[str, str],
                    small_products: bool = True) -> None:
    """Trace ``module`` for one state (1, D) float64 and compile it into an AOTInductor
    package at ``package_path`` carrying ``metadata`` (strings, read by
    ``AOTIModelPackageLoader::get_metadata`` in C++ and by the Python loader);
    ``small_products=False`` leaves the matrix products to BLAS (the benchmark's comparison)."""
    import torch._inductor  # a slow import, only when compiling

    example = torch.zeros(1, dim, dtype=torch.float64)
    with SmallProducts() if small_products else contextlib.nullcontext():
        program = torch.export.export(module, (example,), strict=False)
    torch._inductor.aoti_compile_and_package(
        program, package_path=str(package_path),
        inductor_configs={"aot_inductor.metadata": metadata, "cpp.threads": 1})
