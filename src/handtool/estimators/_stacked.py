"""The stacked DFNN kernel: K networks trained as one, manual gradients, one Adam.

K feed-forward networks of one depth are held as stacked weights
``W[l]: (K, a, b)`` (each network's ``x @ W + b``), every parameter of a
network a view of one row of one flat ``(K, P)`` buffer, so Adam is one
call of torch's fused Adam kernel per step for all K networks together
(networks with as many rows are neighbours, and step as one run). Forward and
backward (MSE loss; relu, tanh, sigmoid or identity; dropout) are written
out by hand: at the study's sizes a step is a handful of tiny matrix
products, and the cost is per-operation overhead, which autograd and
torch's dispatcher multiply.

Measured on a 2-core machine, one thread, DFNN 15-20-20-4, batch 32, per
optimizer step: eager torch with autograd and fused Adam ~1200 us; the same
step written by hand in torch under ``no_grad`` with foreach Adam ~600 us;
this kernel on numpy ~230 us. So on a CPU the kernel runs on numpy (the
:class:`~._backends.Numpy` backend); on a CUDA device on torch tensors
(:class:`~._backends.Torch`), where the launch of a few dozen kernels per step for all
K networks at once is what counts.

Each network trains exactly as it would alone: its own rows, its own
permutation per epoch (seeded by its ``order_seed``), its own validation
set, early stopping, learning rate and Adam step count. Networks of
different widths share a stack padded to the widest: the padded weights
start at zero and their gradients are masked to zero, so Adam (whose
moments stay zero) never moves them. Networks with fewer rows finish their
epoch's batches early; Adam leaves them out of the steps after that (their
moments and step count do not move, not only the gradient), and a network
that stops early leaves the stack at the end of that epoch.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ._backends import Numpy, Torch, backend

__all__ = ["NetResult", "NetSpec", "stack_key", "train_stack"]

_BETA1, _BETA2, _EPS = 0.9, 0.999, 1e-8
# Early stopping as skorch's EarlyStopping: relative improvement threshold.
_THRESHOLD = 1e-4
# Each network's row of the flat buffers is a multiple of this many floats.
_ROW_FLOATS = 64


@dataclass
class NetSpec:
    """One network to train: architecture, training parameters and data.

    ``init`` is the network's state dict as the torch ``MLP`` names it
    (``layers.<i>.weight`` of shape (out, in), ``layers.<i>.bias``), float32.
    """

    n_in: int
    n_out: int
    n_layers: int
    n_units: int
    activation: str
    dropout: float
    lr: float
    batch_size: int
    max_epochs: int
    early_stopping: bool
    patience: int
    X: np.ndarray
    y: np.ndarray
    X_valid: np.ndarray | None
    y_valid: np.ndarray | None
    init: dict[str, np.ndarray]
    order_seed: int
    dropout_seed: int
    owner: str = "DFNNRegressor"
    kind: str = "mlp"
    on_epoch: Callable[[int, float, float | None, float], None] | None = field(
        default=None, repr=False, compare=False
    )


@dataclass
class NetResult:
    """What training one network gave: weights (torch names), curves, or an error."""

    weights: dict[str, np.ndarray] | None
    train_loss: list[float]
    valid_loss: list[float] | None
    durations: list[float]
    error: BaseException | None = None


def stack_key(spec: NetSpec, device: str) -> tuple:
    """Networks with equal keys can share a stack (widths may differ)."""
    wavefront = False
    if spec.kind == "lstm":  # the kernel it gets alone (module imports this one)
        from ._stacked_lstm import uses_wavefront

        wavefront = uses_wavefront(spec.n_layers, spec.n_units)
    return (
        spec.kind,
        wavefront,
        spec.X.shape[1:],
        spec.n_in,
        spec.n_out,
        spec.n_layers,
        spec.activation,
        spec.dropout,
        spec.batch_size,
        spec.X_valid is None,
        device,
    )


# -- the stack ----------------------------------------------------------------


class FlatStack:
    """K networks' parameters as rows of one flat ``(K, P)`` buffer, and their Adam.

    Subclasses lay their layers out on the rows (``_views``), load and
    unload torch state dicts, and compute one step's gradients into
    ``grad``; this class holds the buffers, drops finished networks and
    steps Adam for all of them at once.
    """

    P: int
    xp: Any

    def _allocate(self, flat: np.ndarray, mask: np.ndarray, same: bool) -> None:
        # Rows padded to a multiple of 64 floats, which the layers' views
        # never reach (they stay zero): torch's fused Adam runs its vector
        # loop over whole vectors and a scalar loop over the rest, which
        # rounds differently, so with unpadded rows a network's last
        # parameters took the other loop in a stack than alone (a 5-network
        # 3 x 60 stack: 1e-6 away from the single fits after 3 epochs).
        xp = self.xp
        K = flat.shape[0]
        pad = -flat.shape[1] % _ROW_FLOATS
        flat = np.pad(flat, ((0, 0), (0, pad)))
        mask = np.pad(mask, ((0, 0), (0, pad)))
        width = flat.shape[1]
        self.flat = xp.asarray(flat)
        self.grad = xp.zeros((K, width))
        self.m = xp.zeros((K, width))
        self.v = xp.zeros((K, width))
        self.gmask = None if same else xp.asarray(mask)
        self._rows: dict[tuple[int, int], tuple] = {}
        self._plans: dict[tuple, list] = {}
        self._bind()

    def _bind(self) -> None:
        raise NotImplementedError

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the networks ``rows`` (the others have finished)."""
        self.specs = [self.specs[i] for i in rows]
        idx = self.xp.index(rows)
        for name in ("flat", "grad", "m", "v", "gmask"):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, value[idx])
        self._rows = {}
        self._plans = {}
        self._bind()

    def adam(self, runs: list[tuple[int, int, float, int]]) -> None:
        """One Adam step of the networks in ``runs``; the others do not move.

        ``runs``: ``(first, stop, lr, step)`` for consecutive rows that share
        a learning rate and a step count (``step``: counting this one). One
        call of torch's fused Adam kernel (what ``torch.optim.Adam(...,
        fused=True)`` runs) per learning rate, each run of rows one flat
        tensor: a single pass over the buffers instead of a dozen array
        operations, which at the study's wide networks were a third of a
        step.
        """
        if self.gmask is not None:
            self.grad *= self.gmask
        key = tuple((first, stop, lr) for first, stop, lr, _ in runs)
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = self._plan(runs)
        for lr, tensors, steps, which in plan:
            for tensor, i in zip(steps, which, strict=True):
                tensor.fill_(float(runs[i][3]))
            torch._fused_adam_(
                *tensors,
                [],
                steps,
                lr=lr,
                beta1=_BETA1,
                beta2=_BETA2,
                weight_decay=0.0,
                eps=_EPS,
                amsgrad=False,
                maximize=False,
            )

    def _plan(self, runs: list[tuple[int, int, float, int]]) -> list[tuple]:
        """Per learning rate: the runs' flat weights, gradients and moments,
        their step-count tensors and which runs they are; kept while the
        same runs step (every full batch of an epoch)."""
        by_lr: dict[float, list[int]] = {}
        for i, (_, _, lr, _) in enumerate(runs):
            by_lr.setdefault(lr, []).append(i)
        plan = []
        for lr, which in by_lr.items():
            views = [self._row_tensors(*runs[i][:2]) for i in which]
            tensors = tuple([v[j] for v in views] for j in range(4))
            device = views[0][0].device
            steps = [torch.zeros((), device=device) for _ in which]
            plan.append((lr, tensors, steps, which))
        return plan

    def _row_tensors(self, first: int, stop: int) -> tuple:
        """Rows ``first:stop`` of the weights, gradients and moments, flat torch tensors."""
        key = (first, stop)
        views = self._rows.get(key)
        if views is None:
            views = tuple(
                self.xp.flat_tensor(a[first:stop])
                for a in (self.flat, self.grad, self.m, self.v)
            )
            self._rows[key] = views
        return views

    def arrange(self, permuted: tuple) -> tuple:
        """An epoch's permuted data, laid out for :meth:`batch` (as they are)."""
        return permuted

    def batch(self, arranged: tuple, lo: int, size: int) -> tuple:
        """Rows ``lo:lo + size`` of every network."""
        return tuple(a[:, lo : lo + size] for a in arranged)

    def _masks(
        self, rngs: list, active: np.ndarray, bs: int, n: int, inner: tuple
    ) -> np.ndarray:
        """Dropout's keep masks (K, n, *inner, width), each network's its own.

        A network draws from its own generator at its own width, ``bs`` rows
        even for a short last batch and nothing on a step it sits out, so
        it draws in a stack exactly what it draws alone.
        """
        p = self.dropout
        width = max(s.n_units for s in self.specs)
        out = np.zeros((len(rngs), n, *inner, width), dtype=np.float32)
        for k, (rng, spec) in enumerate(zip(rngs, self.specs, strict=True)):
            if active[k]:
                w = spec.n_units
                out[k, ..., :w] = (rng.random((bs, *inner, w))[:n] >= p) / (1 - p)
        return out

    # What the training loop asks of a stack (see _MLPStack):
    # data(Xs, ys, n) -> tuple of (K, n, ...) arrays, permuted together per epoch;
    # step(batch, counts, keeps) -> per-network "batch loss x batch size" (K,);
    # evaluate(data, counts) -> per-network loss (numpy);
    # keeps(n, rngs, active, bs) -> dropout masks or None;
    # weights(row, flat=None) -> the torch state dict of one network.


class _MLPStack(FlatStack):
    """K networks of one depth as stacked, padded weights on one flat buffer.

    Layer l is one ``(K, a + 1, b)`` block: the weights (input x output) and
    the bias as its last row; every layer's input carries a column of ones,
    so one matrix product gives the layer's output and one its gradient
    (weights and bias together).
    """

    def __init__(self, specs: Sequence[NetSpec], xp: Numpy | Torch) -> None:
        self.specs = list(specs)
        self.xp = xp
        first = specs[0]
        self.depth = first.n_layers
        self.activation = first.activation
        self.dropout = first.dropout
        self.batch_size = first.batch_size
        self.width = max(s.n_units for s in specs)
        self.dims = [first.n_in] + [self.width] * self.depth + [first.n_out]
        self.shapes = [
            (a, b) for a, b in zip(self.dims[:-1], self.dims[1:], strict=True)
        ]
        K = len(specs)
        self.P = sum((a + 1) * b for a, b in self.shapes)
        flat = np.zeros((K, self.P), dtype=np.float32)
        mask = np.zeros((K, self.P), dtype=np.float32)
        for k, spec in enumerate(specs):
            blocks = zip(
                self._views(flat[k : k + 1]),
                self._views(mask[k : k + 1]),
                self._names(),
                strict=True,
            )
            for block, mblock, (name_w, name_b) in blocks:
                weight = np.asarray(spec.init[name_w], dtype=np.float32).T
                bias = np.asarray(spec.init[name_b], dtype=np.float32)
                a, b = weight.shape
                block[0, :a, :b] = weight
                block[0, -1, :b] = bias
                mblock[0, :a, :b] = 1
                mblock[0, -1, :b] = 1
        # Padded units start at zero, and where the activation is zero at zero
        # their weights' gradients are exactly zero (no input reaches them,
        # their zero output moves nothing), so Adam never moves them: only
        # sigmoid (0.5 at zero) needs the gradient mask.
        same = all(s.n_units == self.width for s in specs)
        self._allocate(flat, mask, same or self.activation != "sigmoid")

    def _names(self) -> list[tuple[str, str]]:
        # MLP's Sequential: Linear, activation[, Dropout] per hidden layer, then the head.
        step = 3 if self.dropout > 0 else 2
        idx = [step * i for i in range(self.depth)] + [step * self.depth]
        return [(f"layers.{i}.weight", f"layers.{i}.bias") for i in idx]

    def _views(self, buf: Any) -> list:
        out = []
        offset = 0
        K = buf.shape[0]
        for a, b in self.shapes:
            size = (a + 1) * b
            out.append(buf[:, offset : offset + size].reshape(K, a + 1, b))
            offset += size
        return out

    def _bind(self) -> None:
        self.W = self._views(self.flat)
        self.G = self._views(self.grad)
        self._buffers: dict[tuple[str, int], list] = {}

    def weights(self, k: int, flat: Any = None) -> dict[str, np.ndarray]:
        """Network k's weights, unpadded, named and shaped as the torch MLP's."""
        spec = self.specs[k]
        row = self.xp.numpy(self.flat[k : k + 1] if flat is None else flat)
        out: dict[str, np.ndarray] = {}
        for block, (name_w, name_b) in zip(
            self._views(row), self._names(), strict=True
        ):
            b, a = spec.init[name_w].shape
            out[name_w] = np.ascontiguousarray(block[0, :a, :b].T)
            out[name_b] = np.ascontiguousarray(block[0, -1, :b])
        return out

    # -- one step ------------------------------------------------------------

    def _hidden(self, n: int) -> list:
        """Per batch size: the hidden layers' outputs, each with its ones column."""
        bufs = self._buffers.get(("hidden", n))
        if bufs is None:
            K = self.flat.shape[0]
            bufs = []
            for _ in range(self.depth):
                buf = self.xp.zeros((K, n, self.width + 1))
                buf[:, :, -1] = 1
                bufs.append(buf)
            self._buffers[("hidden", n)] = bufs
        return bufs

    def _grads(self, n: int) -> list:
        """Per batch size: the gradients of the hidden layers' outputs."""
        bufs = self._buffers.get(("grad", n))
        if bufs is None:
            K = self.flat.shape[0]
            bufs = [self.xp.zeros((K, n, self.width)) for _ in range(self.depth)]
            self._buffers[("grad", n)] = bufs
        return bufs

    def forward(self, x: Any, keep: list | None = None) -> tuple[list, list]:
        """Inputs of every layer (with their ones column), and the outputs last.

        ``x`` carries its ones column. Also returns the hidden activations
        before dropout, for their derivative (for relu: after it, which
        gives the same derivative where the gradient is not dropped).
        """
        xp = self.xp
        hs = [x]
        acts = []
        bufs = self._hidden(x.shape[1])
        relu = self.activation == "relu"
        for layer, w in enumerate(self.W):
            if layer == self.depth:
                hs.append(xp.mm(hs[-1], w))
                break
            out = bufs[layer]
            z = out[:, :, :-1]
            xp.mm(hs[-1], w, out=z)
            if relu:  # the whole buffer, contiguous: the ones column stays 1
                xp.relu_(out)
            else:
                xp.activate(self.activation, z)
            if keep is None or relu:
                acts.append(z)
            else:
                acts.append(z * 1)
            if keep is not None:
                z *= keep[layer]
            hs.append(out)
        return hs, acts

    def backward(self, hs: list, acts: list, g: Any, keep: list | None) -> None:
        """Gradients of the loss whose output gradient is ``g`` into ``self.grad``."""
        xp = self.xp
        name = self.activation
        grads = self._grads(g.shape[1])
        for layer in range(self.depth, -1, -1):
            xp.mm(hs[layer].swapaxes(1, 2), g, out=self.G[layer])
            if layer == 0:
                break
            g = xp.mm_t(g, self.W[layer][:, :-1, :], out=grads[layer - 1])
            if keep is not None:
                g *= keep[layer - 1]
            h = acts[layer - 1]
            if name == "relu":
                xp.relu_grad_(g, h)
            elif name == "tanh":
                g *= 1 - h * h
            elif name == "sigmoid":
                g *= h * (1 - h)

    # -- what the training loop asks ------------------------------------------

    def data(self, Xs: list, ys: list, n: int) -> tuple:
        return (
            self.xp.asarray(_padded(Xs, n, ones=1)),
            self.xp.asarray(_padded(ys, n)),
        )

    def keeps(self, n: int, rngs: list, active: np.ndarray, bs: int) -> list | None:
        if self.dropout <= 0:
            return None
        return [
            self.xp.dropout_mask(self._masks(rngs, active, bs, n, ()))
            for _ in range(self.depth)
        ]

    def step(self, batch: tuple, counts: np.ndarray | None, keeps: list | None):
        xp = self.xp
        xb, yb = batch
        n_out = yb.shape[2]
        hs, acts = self.forward(xb, keeps)
        g = hs[-1]  # a fresh array: the residual, then the output gradient
        g -= yb
        if counts is None:
            contrib = xp.sumsq(g)
            g *= 2.0 / (xb.shape[1] * n_out)
        else:
            g *= xp.row_mask(counts, xb.shape[1])
            contrib = xp.sumsq(g)
            scale = np.where(counts > 0, 2.0 / (np.maximum(counts, 1) * n_out), 0.0)
            g *= xp.asarray(scale[:, None, None])
        self.backward(hs, acts, g, keeps)
        return contrib / n_out  # batch mean loss x rows, summed over the epoch

    def evaluate(self, data: tuple, counts: np.ndarray) -> np.ndarray:
        xp = self.xp
        X, Y = data
        hs, _ = self.forward(X)
        d = hs[-1] - Y
        d *= xp.row_mask(counts, X.shape[1])
        return xp.numpy(xp.sumsq(d)) / (counts * Y.shape[2])


# -- training -----------------------------------------------------------------


def _padded(arrays: list[np.ndarray], n: int, ones: int = 0) -> np.ndarray:
    """Stack arrays along a new first axis, padded with zeros to ``n`` along
    their first; ``ones`` columns of ones appended to their last axis."""
    shape = arrays[0].shape
    out = np.zeros((len(arrays), n, *shape[1:-1], shape[-1] + ones), dtype=np.float32)
    for k, a in enumerate(arrays):
        out[k, : len(a), ..., : shape[-1]] = a
    if ones:
        out[..., shape[-1] :] = 1
    return out


def _runs(
    active: np.ndarray, steps: np.ndarray, lr: np.ndarray
) -> list[tuple[int, int, float, int]]:
    """Runs of consecutive active rows with one learning rate and step count."""
    runs: list[tuple[int, int, float, int]] = []
    for row in np.flatnonzero(active):
        key = (float(lr[row]), int(steps[row]))
        if runs and runs[-1][1] == row and runs[-1][2:] == key:
            runs[-1] = (runs[-1][0], row + 1, *key)
        else:
            runs.append((int(row), int(row) + 1, *key))
    return runs


def train_stack(specs: Sequence[NetSpec], device: str = "cpu") -> list[NetResult]:
    """Train the networks of one stack together; one result per spec, in order.

    All specs must share :func:`stack_key`. A network whose training loss
    becomes NaN or infinite gets a ``FloatingPointError`` as its result's
    ``error`` and leaves the stack; the others go on.
    """
    # Networks with as many rows (and one learning rate) next to each other:
    # they step together, so Adam takes them as one run of rows.
    order = sorted(range(len(specs)), key=lambda k: (len(specs[k].X), specs[k].lr))
    with np.errstate(over="ignore", invalid="ignore"):
        trained = _train([specs[k] for k in order], backend(device))
    results: list[NetResult] = [None] * len(specs)  # type: ignore[list-item]
    for k, result in zip(order, trained, strict=True):
        results[k] = result
    return results


def _train(specs: list[NetSpec], xp: Numpy | Torch) -> list[NetResult]:
    K = len(specs)
    if specs[0].kind == "lstm":
        from ._stacked_lstm import lstm_stack

        stack: Any = lstm_stack(specs, xp)
    else:
        stack = _MLPStack(specs, xp)
    bs = specs[0].batch_size
    n = np.array([len(s.X) for s in specs])
    n_max = int(n.max())
    data = stack.data([s.X for s in specs], [s.y for s in specs], n_max)
    has_valid = specs[0].X_valid is not None
    if has_valid:
        nv = np.array([len(s.X_valid) for s in specs])
        vdata = stack.data(
            [s.X_valid for s in specs], [s.y_valid for s in specs], int(nv.max())
        )
    lr = np.array([s.lr for s in specs], dtype=np.float64)
    max_epochs = np.array([s.max_epochs for s in specs])
    order_rngs = [np.random.default_rng(s.order_seed) for s in specs]
    drop_rngs = [np.random.default_rng(s.dropout_seed) for s in specs]
    steps_done = np.zeros(K, dtype=np.int64)
    results = [NetResult(None, [], [] if has_valid else None, []) for _ in specs]
    best = [math.inf] * K
    misses = [0] * K
    best_flat: list[Any] = [None] * K
    live = np.arange(K)  # spec index of each stack row
    gathered = tuple(xp.zeros(a.shape) for a in data)  # an epoch's permuted data
    epoch = 0
    while len(live):
        epoch += 1
        t0 = time.perf_counter()
        nl = n[live]
        # Each network's rows in its own order, as indices into its stacked
        # data's flattened first two axes (one take per array and epoch).
        order = np.zeros((len(live), n_max), dtype=np.int64)
        for row, k in enumerate(live):
            order[row, : n[k]] = order_rngs[k].permutation(n[k])
        order += n_max * np.arange(len(live))[:, None]
        permuted = stack.arrange(
            tuple(
                xp.gather(a, order, out[: len(live)])
                for a, out in zip(data, gathered, strict=True)
            )
        )
        n_steps = math.ceil(nl.max() / bs)
        full_steps = int(nl.min() // bs)
        counts = np.clip(nl[None, :] - bs * np.arange(n_steps)[:, None], 0, bs)
        active = counts > 0
        t = steps_done[live][None, :] + np.cumsum(active, axis=0)
        rngs = [drop_rngs[k] for k in live]
        contribs = []
        runs = None
        for s in range(n_steps):
            lo = s * bs
            batch = stack.batch(permuted, lo, bs)
            keeps = stack.keeps(min(bs, n_max - lo), rngs, active[s], bs)
            step_counts = None if s < full_steps else counts[s]
            contribs.append(stack.step(batch, step_counts, keeps))
            if runs is None or s >= full_steps:
                runs = _runs(active[s], t[s], lr[live])
            else:  # the same rows and groups as the step before, one step on
                runs = [(a, b, r, n + 1) for a, b, r, n in runs]
            stack.adam(runs)
        steps_done[live] += active.sum(axis=0)
        train_loss = sum(xp.numpy(v) for v in contribs) / nl
        if has_valid:
            valid_loss = stack.evaluate(vdata, nv[live])
        duration = time.perf_counter() - t0
        done = np.zeros(len(live), dtype=bool)
        for row, k in enumerate(live):
            spec, res = specs[k], results[k]
            loss = float(train_loss[row])
            res.train_loss.append(loss)
            res.durations.append(duration)
            vloss = None
            if has_valid:
                vloss = float(valid_loss[row])
                res.valid_loss.append(vloss)
            if not math.isfinite(loss):
                res.error = FloatingPointError(
                    f"{spec.owner} training diverged: the training loss is {loss!r} "
                    f"at epoch {epoch}. Lower lr (now {spec.lr!r}) or scale X and y "
                    "(StandardScaler in a Pipeline, TransformedTargetRegressor for y)."
                )
                done[row] = True
                continue
            if spec.on_epoch is not None:
                spec.on_epoch(epoch, loss, vloss, duration)
            if spec.early_stopping:
                if vloss < best[k]:
                    best[k] = vloss - _THRESHOLD * vloss
                    misses[k] = 0
                    best_flat[k] = (epoch, stack.flat[row : row + 1] * 1)
                else:
                    misses[k] += 1
                if misses[k] == spec.patience:
                    done[row] = True
            if epoch >= max_epochs[k]:
                done[row] = True
            if done[row]:
                saved = best_flat[k]
                use = None if saved is None or saved[0] == epoch else saved[1]
                res.weights = stack.weights(row, use)
        if done.any():
            keep = np.flatnonzero(~done)
            live = live[keep]
            if len(live):
                stack.keep(keep)
                data = tuple(a[xp.index(keep)] for a in data)
                if has_valid:
                    vdata = tuple(a[xp.index(keep)] for a in vdata)
                K = len(live)
    return results
