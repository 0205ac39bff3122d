"""The stacked LSTM kernel: K LSTMs trained as one, back-propagation through time by hand.

The LSTM's peer of the DFNN kernel in :mod:`._stacked` (same training
loop, flat buffer and masked Adam): K stacked LSTMs of one depth over
windows ``(K, batch, time, features)``, hidden widths padded to the widest,
the forward pass and its gradient through time written out in array
operations. torch's ``nn.LSTM`` semantics: gates ``i, f, g, o`` from
``x W_ih^T + b_ih + h W_hh^T + b_hh``, ``c' = f c + i g``, ``h' = o
tanh(c')``, dropout on every layer's output but the last, a linear head on
every step, the loss the mean squared error over the finite targets.

A padded hidden unit has zero weights and biases, so its gates are
``i = f = o = 1/2, g = 0`` and its cell and output stay exactly zero; its
gradients are masked, so it never moves.

Where the time goes. At the study's sizes (2 x 20, batch 16) a step is
per-operation overhead: two Python loops over the window's time steps
(forward and back), each step a handful of numpy calls on arrays of a few
hundred numbers, about 2 us each. So the kernel does as few of them per
step as it can (nine forward, seven back, against twenty-two before), on
buffers made once per batch size with their per-step views, each operand
one contiguous block (strided small operands cost numpy about three times
as much); what can be done for every step at once (the input products,
the derivative factors of the backward, the weight gradients) is done so.
Measured on a loaded 2-core machine, one thread, the paired step time of
the previous kernel over this one: 1.2-1.3x for one 2 x 20 network, 1.3x
for a stack of 20 4 x 80 networks (where the matrix products are half the
time). torch's (MKL) products were 1.3-1.8x faster than numpy's on the
large ones, but a network's result then depends on how many share its
stack (it rounds differently), so the products stay with numpy, and a
network in a stack ends bitwise where its own fit ends.

Stacks of two or more layers at most :data:`WAVEFRONT_UNITS` wide (the
study's 2 x 20 among them) run their layers as a wavefront instead
(:mod:`._stacked_lstm_wave`, chosen by :func:`lstm_stack`): there a step is
all call overhead, and the wavefront makes one call serve every layer.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ._stacked import FlatStack, NetSpec, _padded

__all__ = ["LSTMStack", "lstm_stack"]

# Our gate blocks are (o, i, f, g): the three sigmoids first (one pass each
# of the activation covers them), then i, f next to g and the cell state
# (one product gives i g and f c). Our block p is torch's block _TORCH_GATE[p]
# (torch's order is i, f, g, o).
_TORCH_GATE = (3, 0, 1, 2)


def _mat(a: Any) -> Any:
    """A matrix product's operand, its network axis dropped in a one-network
    stack: numpy's 2-D product costs less than its stacked one."""
    return a[0] if a.shape[0] == 1 else a


class _Layer:
    """One layer's forward arrays at one batch size, and their per-step views.

    Time-major and block-major, so that every per-step operand is one
    contiguous block (numpy's element-wise loops on small strided views cost
    about three times their contiguous ones). ``Z`` (T, 5, K, B, H): the
    gates o, i, f, g after their activation, then the cell state of the step
    before (zero at the first), so ``[i, f] * [g, c_prev]`` is one product.
    ``TC``: tanh of the cell state; ``hseq``: the output. ``out`` (K, T, B,
    H + 2): the output network-major, after dropout, with the two ones
    columns of the next layer's (or the head's) biases: the next input
    product's rows.
    """

    def __init__(self, xp: Any, K: int, T: int, B: int, H: int, dropout: bool) -> None:
        self.Z = Z = xp.zeros((T, 5, K, B, H))
        self.TC = TC = xp.zeros((T, K, B, H))
        self.hseq = hseq = xp.zeros((T, K, B, H))
        self.out = xp.zeros((K, T, B, H + 2))
        self.out[..., H:] = 1
        # The raw output network-major, for the recurrent weights' gradient.
        self.hk = xp.zeros((K, T, B, H)) if dropout else self.out[..., :H]
        self.dropped = dropout
        rec = xp.zeros((K, B, 4 * H))
        self.rec = _mat(rec)
        rec_gates = xp.permute(rec.reshape(K, B, 4, H), (2, 0, 1, 3))
        P = xp.zeros((2, K, B, H))
        c_last = xp.zeros((K, B, H))
        self.steps = [
            (
                _mat(hseq[t - 1]) if t else None,
                rec_gates,
                Z[t, :4],
                Z[t, :3],
                Z[t, 1:3],
                Z[t, 3:5],
                P,
                P[0],
                P[1],
                Z[t + 1, 4] if t < T - 1 else c_last,
                TC[t],
                Z[t, 0],
                hseq[t],
            )
            for t in range(T)
        ]


class _Backward:
    """The backward pass's arrays at one batch size (the layers share them).

    ``R`` (T, 2, K, B, H) and ``Q`` (T, 4, K, B, H): the factors of the
    step's ``dh`` and ``dc``, precomputed for every step at once. ``DZ`` (T,
    6, K, B, H): per step ``[dc, dz_o, dz_i, dz_f, dz_g, dc f]``, so ``dc *
    Q`` fills the last four blocks in one product. ``DZk`` (K, T, B, 4H): the
    gate gradients network-major, copied in per step: the recurrent
    product's input, then the weight gradients' rows. ``dH``: the gradient
    of the layer's output (time-major), ``dA`` the same network-major.
    """

    def __init__(self, xp: Any, K: int, T: int, B: int, H: int) -> None:
        self.R = R = xp.zeros((T, 2, K, B, H))
        self.Q = Q = xp.zeros((T, 4, K, B, H))
        self.DZ = DZ = xp.zeros((T, 6, K, B, H))
        self.DZk = DZk = xp.zeros((K, T, B, 4 * H))
        self.dH = dH = xp.zeros((T, K, B, H))
        self.dA = xp.zeros((K, T, B, H))
        dh = xp.zeros((K, B, H))  # dA's part and the recurrent part
        self.dh = _mat(dh)
        self.steps = [
            (
                dH[t],
                dH[t] if t == T - 1 else dh,
                R[t, 0],
                R[t, 1],
                DZ[t, 0],
                DZ[t, 1],
                DZ[t + 1, 5] if t < T - 1 else None,
                DZ[t, 0:1],
                Q[t],
                DZ[t, 2:6],
                DZ[t, 1:5],
                xp.permute(DZk[:, t].reshape(K, B, 4, H), (2, 0, 1, 3)),
                _mat(DZk[:, t]),
            )
            for t in range(T)
        ]


# Stacks of two or more layers at most this many units wide train with the
# layers run as a wavefront (:mod:`._stacked_lstm_wave`); it measured faster
# there, and slower at 80 units.
WAVEFRONT_UNITS = 40


def uses_wavefront(n_layers: int, n_units: int) -> bool:
    """Whether LSTMs of this depth and (widest) width train on the wavefront kernel.

    The two kernels agree to rounding only, so networks that would choose
    differently alone never share a stack (:func:`~._stacked.stack_key`):
    a network then ends bitwise where its own fit ends.
    """
    return n_layers > 1 and n_units <= WAVEFRONT_UNITS


def lstm_stack(specs: Sequence[NetSpec], xp: Any) -> LSTMStack:
    """The stack for ``specs``: the wavefront kernel where it is the faster."""
    if uses_wavefront(specs[0].n_layers, max(s.n_units for s in specs)):
        from ._stacked_lstm_wave import WavefrontLSTMStack

        return WavefrontLSTMStack(specs, xp)
    return LSTMStack(specs, xp)


class LSTMStack(FlatStack):
    """K LSTMs of one depth: per layer an input block ``(K, a + 2, 4H)`` whose
    last two rows are ``b_ih`` and ``b_hh`` (the inputs carry two columns of
    ones), a recurrent block ``(K, H, 4H)``; then the head ``(K, H + 1, out)``.

    The layers run one after the other, each over the window; for stacks of
    two or more layers at most :data:`WAVEFRONT_UNITS` wide,
    :func:`lstm_stack` makes a
    :class:`~._stacked_lstm_wave.WavefrontLSTMStack` instead.
    """

    def __init__(self, specs: Sequence[NetSpec], xp: Any) -> None:
        self.specs = list(specs)
        self.xp = xp
        first = specs[0]
        self.depth = first.n_layers
        self.dropout = first.dropout
        self.H = H = max(s.n_units for s in specs)
        self._T = first.X.shape[1]
        self.shapes: list[tuple[int, int]] = []
        for layer in range(self.depth):
            a = first.n_in if layer == 0 else H
            self.shapes += [(a + 2, 4 * H), (H, 4 * H)]
        self.shapes.append((H + 1, first.n_out))
        self.P = sum(a * b for a, b in self.shapes)
        K = len(specs)
        flat = np.zeros((K, self.P), dtype=np.float32)
        mask = np.zeros((K, self.P), dtype=np.float32)
        for k, spec in enumerate(specs):
            self._load(spec, self._views(flat[k : k + 1]), self._views(mask[k : k + 1]))
        self._allocate(flat, mask, all(s.n_units == H for s in specs))

    def _views(self, buf: Any) -> list:
        out, offset, K = [], 0, buf.shape[0]
        for a, b in self.shapes:
            out.append(buf[:, offset : offset + a * b].reshape(K, a, b))
            offset += a * b
        return out

    def _bind(self) -> None:
        xp, K, H = self.xp, self.flat.shape[0], self.H
        self.W = self._views(self.flat)
        self.G = self._views(self.grad)
        # Per layer: the weights scaled for the sigmoids (forward), and the
        # backward's transposed weights, contiguous: filled at every step,
        # the buffers (and the per-step views of them) kept.
        self._wx_s = [xp.zeros(w.shape) for w in self.W[:-1:2]]
        self._wh_s = [xp.zeros(w.shape) for w in self.W[1:-1:2]]
        self._wx_t = [xp.zeros((K, 4 * H, H)) for _ in range(self.depth)]
        self._wh_t = [xp.zeros((K, 4 * H, H)) for _ in range(self.depth)]
        scale = np.ones(4 * H, dtype=np.float32)
        scale[: 3 * H] = 0.5
        self._scale = xp.asarray(scale)
        self._buffers: dict[int, tuple[list, _Backward]] = {}

    def _gate_slices(self, h: int):
        H = self.H
        for p, q in enumerate(_TORCH_GATE):
            yield slice(q * h, (q + 1) * h), slice(p * H, p * H + h)

    def _load(self, spec: NetSpec, blocks: list, masks: list) -> None:
        h, init = spec.n_units, spec.init
        for layer in range(self.depth):
            wx, wh = blocks[2 * layer][0], blocks[2 * layer + 1][0]
            mx, mh = masks[2 * layer][0], masks[2 * layer + 1][0]
            a_full = wx.shape[0] - 2
            w_ih = init[f"lstm.weight_ih_l{layer}"]
            w_hh = init[f"lstm.weight_hh_l{layer}"]
            a = w_ih.shape[1]
            for rows, cols in self._gate_slices(h):
                wx[:a, cols] = w_ih[rows].T
                wx[a_full, cols] = init[f"lstm.bias_ih_l{layer}"][rows]
                wx[a_full + 1, cols] = init[f"lstm.bias_hh_l{layer}"][rows]
                wh[:h, cols] = w_hh[rows].T
                mx[:a, cols] = 1
                mx[a_full : a_full + 2, cols] = 1
                mh[:h, cols] = 1
        head, mhead = blocks[-1][0], masks[-1][0]
        head[:h] = init["head.weight"].T
        head[-1] = init["head.bias"]
        mhead[:h] = 1
        mhead[-1] = 1

    def weights(self, k: int, flat: Any = None) -> dict[str, np.ndarray]:
        """Network k's weights, unpadded, named and shaped as torch's LSTMNet's."""
        spec = self.specs[k]
        h = spec.n_units
        row = self.xp.numpy(self.flat[k : k + 1] if flat is None else flat)
        blocks = self._views(row)
        out: dict[str, np.ndarray] = {}
        for layer in range(self.depth):
            wx, wh = blocks[2 * layer][0], blocks[2 * layer + 1][0]
            a_full = wx.shape[0] - 2
            a = spec.n_in if layer == 0 else h
            w_ih = np.zeros((4 * h, a), np.float32)
            w_hh = np.zeros((4 * h, h), np.float32)
            b_ih = np.zeros(4 * h, np.float32)
            b_hh = np.zeros(4 * h, np.float32)
            for rows, cols in self._gate_slices(h):
                w_ih[rows] = wx[:a, cols].T
                w_hh[rows] = wh[:h, cols].T
                b_ih[rows] = wx[a_full, cols]
                b_hh[rows] = wx[a_full + 1, cols]
            out[f"lstm.weight_ih_l{layer}"] = w_ih
            out[f"lstm.weight_hh_l{layer}"] = w_hh
            out[f"lstm.bias_ih_l{layer}"] = b_ih
            out[f"lstm.bias_hh_l{layer}"] = b_hh
        head = blocks[-1][0]
        out["head.weight"] = np.ascontiguousarray(head[:h].T)
        out["head.bias"] = np.ascontiguousarray(head[-1])
        return out

    # -- what the training loop asks ------------------------------------------

    def data(self, Xs: list, ys: list, n: int) -> tuple:
        xp = self.xp
        finite = [np.isfinite(y) for y in ys]
        return (
            xp.asarray(_padded(Xs, n, ones=2)),
            xp.asarray(_padded([np.nan_to_num(y) for y in ys], n)),
            xp.asarray(_padded(finite, n)),
        )

    def arrange(self, permuted: tuple) -> tuple:
        # (K, T, N, ...): a batch is one block of rows per network and step.
        return tuple(self.xp.time_rows(a) for a in permuted)

    def batch(self, arranged: tuple, lo: int, size: int) -> tuple:
        return tuple(a[:, :, lo : lo + size] for a in arranged)

    def keeps(self, n: int, rngs: list, active: np.ndarray, bs: int) -> list | None:
        if self.dropout <= 0 or self.depth < 2:
            return None
        return [
            self.xp.dropout_mask(
                self._masks(rngs, active, bs, n, (self._T,))
                .transpose(0, 2, 1, 3)
                .copy()
            )
            for _ in range(self.depth - 1)
        ]

    def _layers(self, K: int, T: int, B: int) -> list[_Layer]:
        dropout = self.dropout > 0
        return [
            _Layer(self.xp, K, T, B, self.H, dropout and layer < self.depth - 1)
            for layer in range(self.depth)
        ]

    def _trained(self, K: int, T: int, B: int) -> tuple[list[_Layer], _Backward]:
        """A training batch size's buffers, made at its first batch and kept."""
        bufs = self._buffers.get(B)
        if bufs is None:
            bufs = self._buffers[B] = (
                self._layers(K, T, B),
                _Backward(self.xp, K, T, B, self.H),
            )
        return bufs

    def forward(self, X: Any, keeps: list | None, layers: list[_Layer]) -> tuple:
        """The outputs (K, T * B, out), and the first layer's input rows.

        ``X`` (K, T, B, features + 2). Each layer's input terms for every
        step are one product before the loop; per step the recurrent
        product and its sum into the gates, one tanh over the four gates
        (the sigmoid gates' weights are halved, exactly: ``sigmoid(x) = (1 +
        tanh(x / 2)) / 2``), two passes finishing the sigmoids, one product
        and one sum for the cell state, its tanh, and the output: nine
        operations, on views made once per batch size.
        """
        xp = self.xp
        K, T, B = X.shape[:3]
        H = self.H
        mm, mul, add, tanh = xp.mm, xp.mul, xp.add, xp.tanh
        A0 = A = xp.contiguous(X).reshape(K, T * B, X.shape[3])
        for layer, buf in enumerate(layers):
            wx_s, wh_s = self._wx_s[layer], self._wh_s[layer]
            mul(self.W[2 * layer], self._scale, out=wx_s)
            mul(self.W[2 * layer + 1], self._scale, out=wh_s)
            z_in = xp.mm(A, wx_s).reshape(K, T, B, 4, H)
            xp.copy(xp.permute(z_in, (1, 3, 0, 2, 4)), out=buf.Z[:, :4])
            wh, rec = _mat(wh_s), buf.rec
            for step in buf.steps:
                h_prev, rec_gates, z4, z3, z_if, z_gc, P, P0, P1, c, tc, z_o, h = step
                if h_prev is not None:
                    mm(h_prev, wh, out=rec)
                    add(z4, rec_gates, out=z4)
                tanh(z4, out=z4)
                _cell(xp, z3, z_if, z_gc, P, P0, P1, c, tc, z_o, h)
            hseq = buf.hseq.swapaxes(0, 1)
            if buf.dropped:
                xp.copy(hseq, out=buf.hk)
            if buf.dropped and keeps is not None:
                mul(hseq, keeps[layer], out=buf.out[..., :H])
            else:
                xp.copy(hseq, out=buf.out[..., :H])
            A = _merged(buf.out, (K, T * B, H + 2))
        return mm(A[..., : H + 1], self.W[-1]), A0

    def _loss(self, out: Any, Y: Any, M: Any) -> tuple[Any, np.ndarray]:
        """The residual masked to the scored targets, and their count per network."""
        out -= Y
        out *= M
        cnt = self.xp.numpy(self.xp.per_network_sum(M))
        return out, np.maximum(cnt, 1)

    def _factors(self, buf: _Layer, back: _Backward) -> None:
        """The backward's per-step factors of ``dh`` and ``dc``, every step at once.

        ``R = [o (1 - tc^2), tc o (1 - o)]`` and ``Q = [g i (1 - i), c_prev
        f (1 - f), i (1 - g^2), f]``: ``dc = dh R[0] + (dc f)`` of the step
        after, the gate gradients ``dz_o = dh R[1]`` and ``[dz_i, dz_f, dz_g,
        dc f] = dc Q``.
        """
        xp = self.xp
        mul, sub = xp.mul, xp.sub
        TC, Q, R = buf.TC, back.Q, back.R
        Z = buf.Z[: TC.shape[0]]  # the wavefront's has a step more
        zo, zi, zf, zg = Z[:, 0], Z[:, 1], Z[:, 2], Z[:, 3]
        q = Q[:, 0:2]
        mul(Z[:, 1:3], Z[:, 1:3], out=q)
        sub(Z[:, 1:3], q, out=q)
        q *= Z[:, 3:5]
        q = Q[:, 2]
        mul(zg, zg, out=q)
        q *= zi
        sub(zi, q, out=q)
        xp.copy(zf, out=Q[:, 3])
        r = R[:, 0]
        mul(TC, TC, out=r)
        r *= zo
        sub(zo, r, out=r)
        r = R[:, 1]
        mul(zo, zo, out=r)
        sub(zo, r, out=r)
        r *= TC

    def step(self, batch: tuple, counts: np.ndarray | None, keeps: list | None):
        xp = self.xp
        mm, mul, add, copy = xp.mm, xp.mul, xp.add, xp.copy
        X, Y, M = batch
        K, T, B = X.shape[:3]
        H = self.H
        if counts is not None:
            M = M * xp.row_mask(counts, B)[:, None]
        layers, back = self._trained(K, T, B)
        out, A0 = self.forward(X, keeps, layers)
        g, cnt = self._loss(out.reshape(K, T, B, -1), Y, M)
        loss = xp.numpy(xp.per_network_sumsq(g)) / cnt
        windows = np.full(K, B) if counts is None else counts
        g *= xp.asarray((2.0 / cnt)[:, None, None, None].astype(np.float32))
        g = g.reshape(K, T * B, -1)
        head_in = _merged(layers[-1].out, (K, T * B, H + 2))[..., : H + 1]
        xp.mm(head_in.swapaxes(1, 2), g, out=self.G[-1])
        dA = _merged(back.dA, (K, T * B, H))
        mm(g, xp.contiguous(self.W[-1][:, :H, :].swapaxes(1, 2)), out=dA)
        DZk = _merged(back.DZk, (K, T * B, 4 * H))
        dh_rec = back.dh
        for layer in range(self.depth - 1, -1, -1):
            buf = layers[layer]
            if keeps is not None and layer < self.depth - 1:
                back.dA *= keeps[layer]
            xp.copy(back.dA.swapaxes(0, 1), out=back.dH)
            self._factors(buf, back)
            wh_t = self._wh_t[layer]
            xp.copy(self.W[2 * layer + 1].swapaxes(1, 2), out=wh_t)
            wh = _mat(wh_t)
            for t in range(T - 1, -1, -1):
                dH, dh, R0, R1, dc, dz_o, dcf_next, dc_b, Q, dzQ, dz, dz_k, dz_rows = (
                    back.steps[t]
                )
                if dcf_next is not None:  # not the last step
                    add(dH, dh, out=dh)
                mul(dh, R0, out=dc)
                mul(dh, R1, out=dz_o)
                if dcf_next is not None:
                    add(dc, dcf_next, out=dc)
                mul(dc_b, Q, out=dzQ)
                copy(dz, out=dz_k)
                if t:
                    mm(dz_rows, wh, out=dh_rec)
            # Weight gradients: sums over time and batch, per network.
            A = A0 if layer == 0 else _merged(layers[layer - 1].out, (K, T * B, H + 2))
            xp.mm(A.swapaxes(1, 2), DZk, out=self.G[2 * layer])
            if T > 1:
                hs = _merged(buf.hk, (K, T * B, H))[:, : (T - 1) * B]
                xp.mm(hs.swapaxes(1, 2), DZk[:, B:], out=self.G[2 * layer + 1])
            else:
                self.G[2 * layer + 1][...] = 0
            if layer:
                wx_t = self._wx_t[layer]
                xp.copy(self.W[2 * layer][:, :H, :].swapaxes(1, 2), out=wx_t)
                xp.mm(DZk, wx_t, out=dA)
        return loss * windows  # batch mean loss x windows, summed over the epoch

    def evaluate(self, data: tuple, counts: np.ndarray) -> np.ndarray:
        X, Y, M = self.arrange(data)
        K, T, B = X.shape[:3]
        out, _ = self.forward(X, None, self._layers(K, T, B))
        g, cnt = self._loss(out.reshape(K, T, B, -1), Y, M)
        return self.xp.numpy(self.xp.per_network_sumsq(g)) / cnt


def _cell(xp: Any, z3, z_if, z_gc, P, P0, P1, c, tc, z_o, h) -> None:
    """One step's cell after the gates' tanh: the sigmoids finished, then
    ``c = [i, f] . [g, c_prev]``, its tanh ``tc`` and the output ``h = o tc``."""
    mul, add = xp.mul, xp.add
    mul(z3, 0.5, out=z3)
    add(z3, 0.5, out=z3)
    mul(z_if, z_gc, out=P)
    add(P0, P1, out=c)
    xp.tanh(c, out=tc)
    mul(z_o, tc, out=h)


def _merged(a: Any, shape: tuple[int, ...]) -> Any:
    """``a`` reshaped to ``shape`` as a view (the kernel writes through it)."""
    out = a.reshape(shape)
    if isinstance(out, np.ndarray) and not np.shares_memory(out, a):
        raise AssertionError(f"a {a.shape} array does not merge to {shape} in place")
    return out
