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
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ._stacked import FlatStack, NetSpec, _padded

__all__ = ["LSTMStack"]

# Our gate blocks are (i, f, o, g), so one sigmoid covers the first three;
# torch's are (i, f, g, o): our block p is torch's block _TORCH_GATE[p].
_TORCH_GATE = (0, 1, 3, 2)


class LSTMStack(FlatStack):
    """K LSTMs of one depth: per layer an input block ``(K, a + 2, 4H)`` whose
    last two rows are ``b_ih`` and ``b_hh`` (the inputs carry two columns of
    ones), a recurrent block ``(K, H, 4H)``; then the head ``(K, H + 1, out)``.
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
        self.W = self._views(self.flat)
        self.G = self._views(self.grad)
        self._buffers: dict[int, list] = {}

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
        # Time-major (T, K, N, ...): each step's slice is contiguous.
        return tuple(self.xp.time_major(a) for a in permuted)

    def batch(self, arranged: tuple, lo: int, size: int) -> tuple:
        return tuple(a[:, :, lo : lo + size] for a in arranged)

    def keeps(self, n: int, rngs: list, active: np.ndarray, bs: int) -> list | None:
        if self.dropout <= 0 or self.depth < 2:
            return None
        return [
            self.xp.dropout_mask(
                self._masks(rngs, active, bs, n, (self._T,))
                .transpose(2, 0, 1, 3)
                .copy()
            )
            for _ in range(self.depth - 1)
        ]

    def _outputs(self, T: int, K: int, B: int) -> list:
        """Per batch size: each layer's output (T, K, B, H + 2), ones in the last two."""
        bufs = self._buffers.get(B)
        if bufs is None:
            bufs = []
            for _ in range(self.depth):
                buf = self.xp.zeros((T, K, B, self.H + 2))
                buf[..., self.H :] = 1
                bufs.append(buf)
            self._buffers[B] = bufs
        return bufs

    def forward(self, X: Any, keeps: list | None) -> tuple[Any, Any, list]:
        """Outputs (T, K, B, out), the head's input, and each layer's cache.

        Time-major, ``X`` (T, K, B, features + 2) included; the gates are
        kept gate-major (T, 4, K, B, H), in our order (i, f, o, g), so each
        gate's block is contiguous; the products run per network on the
        (K, ., 4H) weights, one matrix product per network and step.
        """
        xp = self.xp
        T, K, B = X.shape[:3]
        H = self.H
        A = X
        caches = []
        bufs = self._outputs(T, K, B)
        for layer in range(self.depth):
            wx, wh = self.W[2 * layer], self.W[2 * layer + 1]
            # every step's input terms at once: (K, T*B, a) @ (K, a, 4H)
            gates = xp.gates_major(xp.mm(xp.k_major(A), wx), T, B)
            C = xp.zeros((T, K, B, H))
            TC = xp.zeros((T, K, B, H))
            hseq = xp.zeros((T, K, B, H))
            for t in range(T):
                z = gates[t]
                if t:
                    z += xp.split_gates(xp.mm(hseq[t - 1], wh))
                # sigmoid(x) = (1 + tanh(x / 2)) / 2: one tanh over all four gates.
                sig = z[:3]
                sig *= 0.5
                xp.tanh(z, out=z)
                sig *= 0.5
                sig += 0.5
                c = C[t]
                xp.mul(z[0], z[3], out=c)
                if t:
                    c += z[1] * C[t - 1]
                xp.tanh(c, out=TC[t])
                xp.mul(z[2], TC[t], out=hseq[t])
            out = bufs[layer]
            if keeps is not None and layer < self.depth - 1:
                xp.mul(hseq, keeps[layer], out=out[..., :H])
            else:
                out[..., :H] = hseq
            caches.append((A, gates, C, TC, hseq))
            A = out
        head_in = A[..., : H + 1]
        return xp.mm(head_in, self.W[-1]), head_in, caches

    def _loss(self, out: Any, Y: Any, M: Any) -> tuple[Any, np.ndarray]:
        """The residual masked to the scored targets, and their count per network."""
        out -= Y
        out *= M
        cnt = self.xp.numpy(self.xp.per_network_sum(M))
        return out, np.maximum(cnt, 1)

    def step(self, batch: tuple, counts: np.ndarray | None, keeps: list | None):
        xp = self.xp
        X, Y, M = batch
        T, K, B = X.shape[:3]
        H = self.H
        if counts is not None:
            M = M * xp.row_mask(counts, B)[None]
        out, head_in, caches = self.forward(X, keeps)
        g, cnt = self._loss(out, Y, M)
        loss = xp.numpy(xp.per_network_sumsq(g)) / cnt
        windows = np.full(K, B) if counts is None else counts
        g *= xp.asarray((2.0 / cnt)[:, None, None].astype(np.float32))
        xp.mm(xp.k_major(head_in).swapaxes(1, 2), xp.k_major(g), out=self.G[-1])
        dA = xp.mm(g, xp.contiguous(self.W[-1][:, :H, :].swapaxes(1, 2)))
        for layer in range(self.depth - 1, -1, -1):
            A, gates, C, TC, hseq = caches[layer]
            wx, wh = self.W[2 * layer], self.W[2 * layer + 1]
            dH = dA
            if keeps is not None and layer < self.depth - 1:
                dH = dH * keeps[layer]
            # The gates' derivatives: a (1 - a) for the sigmoids, 1 - a^2 for tanh.
            D = 1 - gates
            D *= gates
            tg = gates[:, 3]
            D[:, 3] = 1 - tg * tg
            # dL/dc through h = o tanh(c): dh * o * (1 - tanh(c)^2).
            oD = TC * TC
            oD -= 1
            oD *= gates[:, 2]
            oD *= -1
            DZ = xp.zeros((T, 4, K, B, H))
            wh_t = xp.contiguous(wh.swapaxes(1, 2))
            dh_next = dc_next = None
            for t in range(T - 1, -1, -1):
                dh = dH[t] if dh_next is None else dH[t] + dh_next
                z, dz = gates[t], DZ[t]
                xp.mul(dh, TC[t], out=dz[2])
                dc = dh * oD[t]
                if dc_next is not None:
                    dc += dc_next
                if t:
                    xp.mul(dc, C[t - 1], out=dz[1])
                xp.mul(dc, z[3], out=dz[0])
                xp.mul(dc, z[0], out=dz[3])
                dz *= D[t]
                if t:
                    dc_next = dc * z[1]
                    dh_next = xp.mm(xp.join_gates(dz), wh_t)
            # Weight gradients: sums over time and batch, per network.
            DZk = xp.k_major_gates(DZ)  # (K, T * B, 4H)
            xp.mm(xp.k_major(A).swapaxes(1, 2), DZk, out=self.G[2 * layer])
            if T > 1:
                xp.mm(
                    xp.k_major(hseq[:-1]).swapaxes(1, 2),
                    DZk[:, B:],
                    out=self.G[2 * layer + 1],
                )
            else:
                self.G[2 * layer + 1][...] = 0
            if layer:
                wx_t = xp.contiguous(wx[:, :H, :].swapaxes(1, 2))
                dA = xp.time_major_rows(xp.mm(DZk, wx_t), T, B)
        return loss * windows  # batch mean loss x windows, summed over the epoch

    def evaluate(self, data: tuple, counts: np.ndarray) -> np.ndarray:
        X, Y, M = self.arrange(data)
        out, _, _ = self.forward(X, None)
        g, cnt = self._loss(out, Y, M)
        return self.xp.numpy(self.xp.per_network_sumsq(g)) / cnt
