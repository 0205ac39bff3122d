"""The stacked LSTM kernel for narrow networks: the layers run as a wavefront.

:class:`WavefrontLSTMStack` trains what :class:`~._stacked_lstm.LSTMStack`
does (same weights layout, data, dropout and loss; the same arithmetic to
rounding), for stacks of two or more layers up to
:data:`~._stacked_lstm.WAVEFRONT_UNITS` units wide, where a step is
per-call overhead: step ``s`` of the wavefront runs layer ``l`` at time
``s - l`` for every layer at once, so ``T + L - 1`` steps of ten numpy calls
(forward) and seven (back) do the work of ``T L`` steps of nine and seven,
and each layer's step takes one product for all four gates from ``[h below
(or x), own h before, 1, 1]``. Measured side by side on a loaded 2-core
machine, one thread, per optimizer step against the layer-by-layer kernel:
1.24x faster for one 2 x 20 network, 1.68x for one 5 x 20, 1.16x for one 2 x
40, 1.09x for 5 stacked 2 x 20; even (0.97-1.00) for 25 stacked 2 x 20 and
5 stacked 3 x 40, and 0.87-0.98x for 80 units, whose products are then
better made over the whole window at once (the other kernel).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._stacked_lstm import LSTMStack, _cell, _mat, _merged

__all__ = ["WavefrontLSTMStack"]


def _active(s: int, T: int, L: int) -> tuple[int, int]:
    """The layers ``lo:hi`` that wavefront step ``s`` runs (layer l at time s - l)."""
    return max(0, s - T + 1), min(L, s + 1)


class _Forward:
    """The forward pass's arrays at one batch size, and their per-step views.

    The layers run as a wavefront: step ``s`` runs layer ``l`` at time
    ``s - l`` for every layer at once, so one numpy call per operation
    serves all of them (``T + L - 1`` steps of one call each, not ``T L``).
    Arrays are step-major, then block, then layer: every per-step operand
    is one contiguous block where all layers run (numpy's element-wise
    loops on small strided views cost about three times their contiguous
    ones).

    ``In`` (S + 1, L, K, B, D + H + 2): a layer's step input ``[h below
    (or x), own h before, 1, 1]``, so one product gives all four gates.
    ``Z`` (S + 1, 5, L, K, B, H): the gates o, i, f, g after their
    activation, then the cell state of the step before (zero at the first),
    so ``[i, f] * [g, c_prev]`` is one product. ``TC``: tanh of the cell
    state; ``Hs``: the outputs. ``head`` (K, T, B, H + 2): the last layer's
    outputs network-major with the head's ones column.
    """

    def __init__(self, xp: Any, K: int, T: int, B: int, H: int, L: int, D: int) -> None:
        S = T + L - 1
        C = D + H + 2
        self.In = In = xp.zeros((S + 1, L, K, B, C))
        In[..., D + H :] = 1
        self.Z = Z = xp.zeros((S + 1, 5, L, K, B, H))
        self.TC = TC = xp.zeros((S, L, K, B, H))
        self.Hs = Hs = xp.zeros((S, L, K, B, H))
        self.head = xp.zeros((K, T, B, H + 2))
        self.head[..., H:] = 1
        # Dropout's masks of the layers' outputs, wavefront-major; the last
        # layer's (the head's input, no dropout) ones, for the backward.
        self.keep = xp.zeros((S, L, K, B, H))
        self.keep[:, L - 1] = 1
        pre = xp.zeros((L, K, B, 4 * H))
        pre_gates = xp.permute(pre.reshape(L, K, B, 4, H), (3, 0, 1, 2, 4))
        P = xp.zeros((2, L, K, B, H))
        self.steps = []
        for s in range(S):
            lo, hi = _active(s, T, L)
            n = hi - lo
            up = min(hi, L - 1)  # layers lo:up feed the layer above
            own = max(lo, s - T + 2)  # layers own:hi run again next step
            self.steps.append(
                (
                    _mat(In[s, lo:hi].reshape(n * K, B, C)),
                    (lo, hi),
                    _mat(pre[lo:hi].reshape(n * K, B, 4 * H)),
                    pre_gates[:, lo:hi],
                    Z[s, :4, lo:hi],
                    Z[s, :3, lo:hi],
                    Z[s, 1:3, lo:hi],
                    Z[s, 3:5, lo:hi],
                    P[:, lo:hi],
                    P[0, lo:hi],
                    P[1, lo:hi],
                    Z[s + 1, 4, lo:hi],
                    TC[s, lo:hi],
                    Z[s, 0, lo:hi],
                    Hs[s, lo:hi],
                    (Hs[s, lo:up], In[s + 1, lo + 1 : up + 1, ..., :H])
                    if up > lo
                    else None,
                    self.keep[s, lo:up] if up > lo else None,
                    (Hs[s, own:hi], In[s + 1, own:hi, ..., D : D + H])
                    if hi > own
                    else None,
                )
            )


class _Backward:
    """The backward pass's arrays at one batch size, wavefront as the forward's.

    ``DIn`` (S + 1, L, K, B, 8H): a layer's step input ``[dz of the layer
    above at this time (the head's output gradient for the last layer), own
    dz of the time after]``, so one product with ``[W_ih above^T; W_hh^T]``
    gives the step's ``dh``. ``R`` (S, 2, L, K, B, H) and ``Q`` (S, 4, L, K,
    B, H): the factors of ``dh`` and ``dc``, for every step at once. ``DZ``
    (S + 1, 6, L, K, B, H): per step ``[dc, dz_o, dz_i, dz_f, dz_g, dc f]``,
    so ``dc * Q`` fills the last four blocks in one product. ``DZk``, ``Ink``:
    one layer's gate gradients and step inputs network-major, for its weight
    gradients.
    """

    def __init__(
        self, xp: Any, K: int, T: int, B: int, H: int, L: int, D: int, keep: Any
    ) -> None:
        S = T + L - 1
        self.DIn = DIn = xp.zeros((S + 1, L, K, B, 8 * H))
        self.R = R = xp.zeros((S, 2, L, K, B, H))
        self.Q = Q = xp.zeros((S, 4, L, K, B, H))
        self.DZ = DZ = xp.zeros((S + 1, 6, L, K, B, H))
        self.DZk = xp.zeros((K, T, B, 4 * H))
        self.Ink = xp.zeros((K, T, B, D + H + 2))
        self.Gc = xp.zeros((K, D + H + 2, 4 * H))
        dh = xp.zeros((L, K, B, H))
        self.below = xp.zeros((L, K, B, H))  # the dropout case's second product
        rows = xp.permute(DIn.reshape(S + 1, L, K, B, 2, 4, H), (0, 4, 5, 1, 2, 3, 6))
        self.steps = []
        for s in range(S - 1, -1, -1):
            lo, hi = _active(s, T, L)
            n = hi - lo
            down = max(lo, 1)  # layers down:hi feed the layer below
            own = min(hi, s)  # layers lo:own ran the step before
            self.steps.append(
                (
                    (lo, hi),
                    _mat(DIn[s, lo:hi].reshape(n * K, B, 8 * H)),
                    _mat(dh[lo:hi].reshape(n * K, B, H)),
                    dh[lo:hi],
                    R[s, 0, lo:hi],
                    R[s, 1, lo:hi],
                    DZ[s, 0, lo:hi],
                    DZ[s, 1, lo:hi],
                    DZ[s + 1, 5, lo:hi],
                    DZ[s, 0:1, lo:hi],
                    Q[s, :, lo:hi],
                    DZ[s, 2:6, lo:hi],
                    (DZ[s, 1:5, down:hi], rows[s - 1, 0, :, down - 1 : hi - 1])
                    if s and hi > down
                    else None,
                    (DZ[s, 1:5, lo:own], rows[s - 1, 1, :, lo:own])
                    if s and own > lo
                    else None,
                    # the dropout case: the product of the layer above's dz apart
                    _mat(DIn[s, lo:hi, ..., : 4 * H].reshape(n * K, B, 4 * H)),
                    _mat(DIn[s, lo:hi, ..., 4 * H :].reshape(n * K, B, 4 * H)),
                    _mat(self.below[lo:hi].reshape(n * K, B, H)),
                    self.below[lo:hi],
                    keep[s, lo:hi],
                )
            )


class WavefrontLSTMStack(LSTMStack):
    """:class:`~._stacked_lstm.LSTMStack` with the layers run as a wavefront."""

    def _bind(self) -> None:
        xp, K, H, L = self.xp, self.flat.shape[0], self.H, self.depth
        self._D = D = max(self.specs[0].n_in, H)  # a step input's first block
        n_out = self.specs[0].n_out
        self.W = self._views(self.flat)
        self.G = self._views(self.grad)
        # Each layer's weights as its one step product takes them, filled at
        # every optimizer step (the buffers and their views kept): forward
        # [W_ih; W_hh; b_ih; b_hh] with the sigmoid gates' columns halved
        # (exactly: sigmoid(x) = (1 + tanh(x / 2)) / 2, one tanh for all
        # four gates); backward [W_ih of the layer above (the head's weights
        # for the last layer); W_hh], transposed.
        self._Wc = Wc = xp.zeros((L, K, D + H + 2, 4 * H))
        self._Wb = Wb = xp.zeros((L, K, 8 * H, H))
        ranges = {(lo, hi) for lo in range(L) for hi in range(lo + 1, L + 1)}
        self._wc = {
            r: _mat(Wc[r[0] : r[1]].reshape(-1, D + H + 2, 4 * H)) for r in ranges
        }
        self._wb = {r: _mat(Wb[r[0] : r[1]].reshape(-1, 8 * H, H)) for r in ranges}
        self._wb_split = {
            r: (
                _mat(Wb[r[0] : r[1], :, : 4 * H].reshape(-1, 4 * H, H)),
                _mat(Wb[r[0] : r[1], :, 4 * H :].reshape(-1, 4 * H, H)),
            )
            for r in ranges
        }
        scale = np.ones(4 * H, dtype=np.float32)
        scale[: 3 * H] = 0.5
        self._scale = xp.asarray(scale)
        self._buffers: dict[int, tuple[_Forward, _Backward]] = {}  # type: ignore[assignment]
        self._n_out = n_out

    def _fill_weights(self) -> None:
        xp, H, D, L = self.xp, self.H, self._D, self.depth
        mul, copy = xp.mul, xp.copy
        for layer in range(L):
            wx, wh, wc = self.W[2 * layer], self.W[2 * layer + 1], self._Wc[layer]
            a = wx.shape[1] - 2
            mul(wx[:, :a], self._scale, out=wc[:, :a])
            mul(wh, self._scale, out=wc[:, D : D + H])
            mul(wx[:, a:], self._scale, out=wc[:, D + H :])
            wb = self._Wb[layer]
            if layer < L - 1:
                copy(self.W[2 * layer + 2][:, :H].swapaxes(1, 2), out=wb[:, : 4 * H])
            else:
                copy(self.W[-1][:, :H].swapaxes(1, 2), out=wb[:, : self._n_out])
            copy(wh.swapaxes(1, 2), out=wb[:, 4 * H :])

    def _trained(self, K: int, T: int, B: int) -> tuple[_Forward, _Backward]:
        """A training batch size's buffers, made at its first batch and kept."""
        bufs = self._buffers.get(B)
        if bufs is None:
            args = (self.xp, K, T, B, self.H, self.depth, self._D)
            fw = _Forward(*args)
            bufs = self._buffers[B] = (fw, _Backward(*args, fw.keep))
        return bufs

    def forward(self, X: Any, keeps: list | None, fw: _Forward) -> Any:
        """The outputs (K, T * B, out), from ``X`` (K, T, B, features + 2).

        Per wavefront step: the gates' product, one tanh over the four
        gates, two passes finishing the sigmoids, one product and one sum
        for the cell state, its tanh, the output, and its two copies into
        the next step's inputs: ten numpy calls for all layers, on views
        made once per batch size.
        """
        xp = self.xp
        K, T, B = X.shape[:3]
        H, L = self.H, self.depth
        mm, mul, tanh, copy = xp.mm, xp.mul, xp.tanh, xp.copy
        self._fill_weights()
        n_in = X.shape[3] - 2
        copy(xp.permute(X[..., :n_in], (1, 0, 2, 3)), out=fw.In[:T, 0, ..., :n_in])
        dropout = keeps is not None
        if dropout:
            for layer in range(L - 1):
                copy(
                    xp.permute(keeps[layer], (1, 0, 2, 3)),
                    out=fw.keep[layer : layer + T, layer],
                )
        wc = self._wc
        for step in fw.steps:
            x, lohi, pre, pre_gates, z4, z3, z_if, z_gc = step[:8]
            P, P0, P1, c, tc, z_o, h, up, keep, own = step[8:]
            mm(x, wc[lohi], out=pre)
            tanh(pre_gates, out=z4)
            _cell(xp, z3, z_if, z_gc, P, P0, P1, c, tc, z_o, h)
            if up is not None:
                if dropout:
                    mul(up[0], keep, out=up[1])
                else:
                    copy(up[0], out=up[1])
            if own is not None:
                copy(own[0], out=own[1])
        copy(xp.permute(fw.Hs[L - 1 :, L - 1], (1, 0, 2, 3)), out=fw.head[..., :H])
        head_in = _merged(fw.head, (K, T * B, H + 2))[..., : H + 1]
        return mm(head_in, self.W[-1])

    def step(self, batch: tuple, counts: np.ndarray | None, keeps: list | None):
        xp = self.xp
        mm, mul, add, copy = xp.mm, xp.mul, xp.add, xp.copy
        X, Y, M = batch
        K, T, B = X.shape[:3]
        H, L, D = self.H, self.depth, self._D
        if counts is not None:
            M = M * xp.row_mask(counts, B)[:, None]
        fw, back = self._trained(K, T, B)
        out = self.forward(X, keeps, fw)
        g, cnt = self._loss(out.reshape(K, T, B, -1), Y, M)
        loss = xp.numpy(xp.per_network_sumsq(g)) / cnt
        windows = np.full(K, B) if counts is None else counts
        g *= xp.asarray((2.0 / cnt)[:, None, None, None].astype(np.float32))
        n_out = g.shape[3]
        copy(
            xp.permute(g, (1, 0, 2, 3)),
            out=back.DIn[L - 1 : L - 1 + T, L - 1, ..., :n_out],
        )
        g = g.reshape(K, T * B, n_out)
        head_in = _merged(fw.head, (K, T * B, H + 2))[..., : H + 1]
        mm(head_in.swapaxes(1, 2), g, out=self.G[-1])
        self._factors(fw, back)
        dropout = keeps is not None
        wb, wb_split = self._wb, self._wb_split
        for step in back.steps:
            lohi, din, dh_rows, dh, R0, R1, dc, dz_o, dcf_next, dc_b, Q, dzQ = step[:12]
            down, own, din_up, din_own, below_rows, below, keep = step[12:]
            if dropout:
                w_up, w_own = wb_split[lohi]
                mm(din_up, w_up, out=below_rows)
                below *= keep
                mm(din_own, w_own, out=dh_rows)
                add(dh, below, out=dh)
            else:
                mm(din, wb[lohi], out=dh_rows)
            mul(dh, R0, out=dc)
            mul(dh, R1, out=dz_o)
            add(dc, dcf_next, out=dc)
            mul(dc_b, Q, out=dzQ)
            if down is not None:
                copy(down[0], out=down[1])
            if own is not None:
                copy(own[0], out=own[1])
        # Weight gradients: sums over time and batch, per network and layer.
        DZk = _merged(back.DZk, (K, T * B, 4 * H))
        Ink = _merged(back.Ink, (K, T * B, D + H + 2))
        Gc = back.Gc
        for layer in range(L):
            copy(
                xp.permute(back.DZ[layer : layer + T, 1:5, layer], (2, 0, 3, 1, 4)),
                out=back.DZk.reshape(K, T, B, 4, H),
            )
            copy(
                xp.permute(fw.In[layer : layer + T, layer], (1, 0, 2, 3)), out=back.Ink
            )
            mm(Ink.swapaxes(1, 2), DZk, out=Gc)
            gx, gh = self.G[2 * layer], self.G[2 * layer + 1]
            a = gx.shape[1] - 2
            copy(Gc[:, :a], out=gx[:, :a])
            copy(Gc[:, D + H :], out=gx[:, a:])
            copy(Gc[:, D : D + H], out=gh)
        return loss * windows  # batch mean loss x windows, summed over the epoch

    def evaluate(self, data: tuple, counts: np.ndarray) -> np.ndarray:
        X, Y, M = self.arrange(data)
        K, T, B = X.shape[:3]
        fw = _Forward(self.xp, K, T, B, self.H, self.depth, self._D)
        out = self.forward(X, None, fw)
        g, cnt = self._loss(out.reshape(K, T, B, -1), Y, M)
        return self.xp.numpy(self.xp.per_network_sumsq(g)) / cnt
