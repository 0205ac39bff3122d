"""The tiny array backends the stacked kernels are written against (private).

The kernels in :mod:`._stacked` and :mod:`._stacked_lstm` use array
operators and these few functions only, so one kernel runs on numpy
(:class:`Numpy`, the CPU, where numpy's per-operation overhead is about a
quarter of torch's) and on torch tensors (:class:`Torch`, a CUDA device).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.special import expit

__all__ = ["Numpy", "Torch", "backend"]


class Numpy:
    """float32 numpy arrays on the CPU."""

    def asarray(self, a: Any) -> Any:
        return np.ascontiguousarray(a, dtype=np.float32)

    def zeros(self, shape: tuple[int, ...]) -> Any:
        return np.zeros(shape, dtype=np.float32)

    def numpy(self, a: Any) -> np.ndarray:
        return np.asarray(a)

    def index(self, idx: np.ndarray) -> Any:
        return idx

    def contiguous(self, a: Any) -> Any:
        """A C-contiguous copy of a view (a transposed matrix multiplies faster so)."""
        return np.ascontiguousarray(a)

    def flat_tensor(self, a: Any) -> Any:
        """A 1-D torch tensor sharing the memory of contiguous rows ``a``."""
        return torch.from_numpy(a.reshape(-1))

    def gather(self, a: Any, idx: np.ndarray, out: Any) -> Any:
        """``out[k, i] = a.reshape(K * n, ...)[idx[k, i]]``: rows of every network.

        One ``take`` over the first two axes flattened, into ``out``:
        indexing with a row and a column index array took 4.5x longer.
        """
        K, n = idx.shape
        flat_out = out.reshape(K * n, -1)
        # The indices are in range; mode="clip" lets take write straight into
        # out (with "raise" it goes through a temporary first).
        np.take(
            a.reshape(K * n, -1), idx.reshape(-1), axis=0, out=flat_out, mode="clip"
        )
        return out

    def relu_(self, a: Any) -> None:
        """In place, with torch's kernel: numpy's ``maximum`` on the (K, 32, w)
        view of the block took 4-19x longer (K 1-25, w 10-80)."""
        torch.from_numpy(a).relu_()

    def relu_grad_(self, g: Any, h: Any) -> None:
        """``g *= h > 0`` in place (``h`` a strided view).

        torch's ``threshold_backward`` (one pass) where the rows are 40
        wide or more and K > 1 (1.2-1.8x faster there); numpy's multiply by
        the mask below that, where torch's per-call cost and its strided
        loop over short rows lose (1.4x slower at K = 25, width 10).
        """
        if g.shape[0] > 1 and g.shape[-1] >= 40:
            tg = torch.from_numpy(g)
            torch.ops.aten.threshold_backward.grad_input(
                tg, torch.from_numpy(h), 0, grad_input=tg
            )
        else:
            np.multiply(g, h > 0, out=g)

    def mm_t(self, a: Any, b: Any, out: Any) -> Any:
        """``a @ b.T`` per network into ``out`` (``b`` a strided view).

        numpy's product of a contiguous transposed copy (OpenBLAS multiplies
        a transposed view at half speed). torch's batched product (MKL) on
        the view was 1.1-1.8x faster from 60 x 60 up, but its results
        depend on the stack's size: a network of a 3-network 2 x 100 stack
        ended 6e-8 away from its own fit after 3 epochs (0 with numpy's).
        """
        np.matmul(a, np.ascontiguousarray(b.swapaxes(1, 2)), out=out)
        return out

    def mm(self, a: Any, b: Any, out: Any = None) -> Any:
        return np.matmul(a, b, out=out)

    def sumsq(self, d: Any) -> np.ndarray:
        return np.einsum("kbo,kbo->k", d, d)

    def sqrt(self, v: Any, out: Any) -> None:
        np.sqrt(v, out=out)

    def mul(self, a: Any, b: Any, out: Any) -> None:
        np.multiply(a, b, out=out)

    def tanh(self, a: Any, out: Any) -> None:
        np.tanh(a, out=out)

    def add(self, a: Any, b: Any, out: Any) -> None:
        np.add(a, b, out=out)

    def sub(self, a: Any, b: Any, out: Any) -> None:
        np.subtract(a, b, out=out)

    def permute(self, a: Any, axes: tuple[int, ...]) -> Any:
        return a.transpose(axes)

    def copy(self, a: Any, out: Any) -> None:
        np.copyto(out, a)

    def time_rows(self, a: Any) -> Any:
        """(K, N, T, ...) -> contiguous (K, T, N, ...)."""
        return np.ascontiguousarray(a.swapaxes(1, 2))

    def per_network_sum(self, a: Any) -> Any:
        """Sum over every axis but the first."""
        return a.sum(axis=tuple(range(1, a.ndim)))

    def per_network_sumsq(self, a: Any) -> Any:
        a = a.reshape(a.shape[0], -1)
        return np.einsum("kn,kn->k", a, a)

    def div(self, a: Any, b: Any, out: Any) -> None:
        np.divide(a, b, out=out)

    def activate(self, name: str, z: Any) -> None:
        if name == "relu":
            np.maximum(z, 0, out=z)
        elif name == "tanh":
            np.tanh(z, out=z)
        elif name == "sigmoid":
            expit(z, out=z)

    def row_mask(self, counts: np.ndarray, n: int) -> Any:
        return (np.arange(n)[None, :] < counts[:, None])[:, :, None].astype(np.float32)

    def dropout_mask(self, keep: np.ndarray) -> Any:
        return keep


class Torch:
    """float32 torch tensors on one device (a CUDA GPU)."""

    def __init__(self, device: str) -> None:
        import torch

        self.torch = torch
        self.device = torch.device(device)

    def asarray(self, a: Any) -> Any:
        return self.torch.as_tensor(
            np.ascontiguousarray(a, dtype=np.float32), device=self.device
        )

    def zeros(self, shape: tuple[int, ...]) -> Any:
        return self.torch.zeros(shape, dtype=self.torch.float32, device=self.device)

    def numpy(self, a: Any) -> np.ndarray:
        if isinstance(a, np.ndarray):
            return a
        return a.detach().cpu().numpy()

    def index(self, idx: np.ndarray) -> Any:
        return self.torch.as_tensor(idx, device=self.device)

    def contiguous(self, a: Any) -> Any:
        return a.contiguous()

    def flat_tensor(self, a: Any) -> Any:
        return a.view(-1)

    def gather(self, a: Any, idx: np.ndarray, out: Any) -> Any:
        K, n = idx.shape
        flat = self.torch.as_tensor(idx.reshape(-1), device=self.device)
        self.torch.index_select(a.reshape(K * n, -1), 0, flat, out=out.view(K * n, -1))
        return out

    def relu_(self, a: Any) -> None:
        a.relu_()

    def relu_grad_(self, g: Any, h: Any) -> None:
        self.torch.ops.aten.threshold_backward.grad_input(g, h, 0, grad_input=g)

    def mm_t(self, a: Any, b: Any, out: Any) -> Any:
        self.torch.bmm(a, b.transpose(1, 2), out=out)
        return out

    def mm(self, a: Any, b: Any, out: Any = None) -> Any:
        r = self.torch.matmul(a, b)
        if out is None:
            return r
        out.copy_(r)
        return out

    def sumsq(self, d: Any) -> np.ndarray:
        return d.square().sum(dim=(1, 2))

    def sqrt(self, v: Any, out: Any) -> None:
        self.torch.sqrt(v, out=out)

    def mul(self, a: Any, b: Any, out: Any) -> None:
        self.torch.mul(a, b, out=out)

    def tanh(self, a: Any, out: Any) -> None:
        self.torch.tanh(a, out=out)

    def add(self, a: Any, b: Any, out: Any) -> None:
        self.torch.add(a, b, out=out)

    def sub(self, a: Any, b: Any, out: Any) -> None:
        self.torch.sub(a, b, out=out)

    def permute(self, a: Any, axes: tuple[int, ...]) -> Any:
        return a.permute(axes)

    def copy(self, a: Any, out: Any) -> None:
        out.copy_(a)

    def time_rows(self, a: Any) -> Any:
        return a.transpose(1, 2).contiguous()

    def per_network_sum(self, a: Any) -> Any:
        return a.sum(dim=tuple(range(1, a.ndim)))

    def per_network_sumsq(self, a: Any) -> Any:
        return a.square().sum(dim=tuple(range(1, a.ndim)))

    def div(self, a: Any, b: Any, out: Any) -> None:
        self.torch.div(a, b, out=out)

    def activate(self, name: str, z: Any) -> None:
        if name == "relu":
            z.clamp_min_(0)
        elif name == "tanh":
            z.tanh_()
        elif name == "sigmoid":
            z.sigmoid_()

    def row_mask(self, counts: np.ndarray, n: int) -> Any:
        return self.asarray(
            (np.arange(n)[None, :] < counts[:, None])[:, :, None].astype(np.float32)
        )

    def dropout_mask(self, keep: np.ndarray) -> Any:
        return self.asarray(keep)


def backend(device: str) -> Numpy | Torch:
    """numpy on the CPU, torch tensors on any other device."""
    return Numpy() if device == "cpu" else Torch(device)
