"""One-row numpy forward passes of the fitted torch modules (private).

These implement :class:`~handtool.streaming.StepperProtocol`:
``step(row) -> ndarray`` (an internal buffer, overwritten by the next call)
and ``reset()``. Weights are copied out of torch once, as float64, and every
intermediate lives in a buffer allocated here, so a step allocates no array.
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit

from .._stepper import Stateless

__all__ = ["LSTMStepper", "MLPStepper"]


def _activation(name: str):
    if name == "relu":
        return lambda a: np.maximum(a, 0.0, out=a)
    if name == "tanh":
        return lambda a: np.tanh(a, out=a)
    if name == "sigmoid":
        return lambda a: expit(a, out=a)
    if name == "identity":
        return None
    raise ValueError(f"no stepper for activation={name!r}")


class MLPStepper(Stateless):
    """``x -> act(W1 x + b1) -> ... -> W_out h + b_out`` on preallocated buffers."""

    def __init__(
        self, weights: list[np.ndarray], biases: list[np.ndarray], activation: str
    ):
        self._w = [np.ascontiguousarray(w, dtype=np.float64) for w in weights]
        self._b = [np.ascontiguousarray(b, dtype=np.float64) for b in biases]
        self._buf = [np.empty(w.shape[0]) for w in self._w]
        self._act = _activation(activation)
        self.n_in = self._w[0].shape[1]
        self.n_out = self._w[-1].shape[0]

    def step(self, row: np.ndarray) -> np.ndarray:
        h = row
        last = len(self._w) - 1
        act = self._act
        for i, (w, b, buf) in enumerate(zip(self._w, self._b, self._buf, strict=True)):
            np.matmul(w, h, out=buf)
            buf += b
            if i < last and act is not None:
                act(buf)
            h = buf
        return h


class LSTMStepper:
    """A stateful LSTM stack, one row per call, with torch's gate equations.

    Gates per layer (torch order i, f, g, o, reordered here to i, f, o, g so
    the three sigmoid gates are one contiguous slice)::

        z = [x, h];  a = W z + b
        i, f, o = sigmoid(a[:3H]);  g = tanh(a[3H:])
        c = f * c + i * g;  h = o * tanh(c)

    ``reset()`` zeroes h and c: call it at the start of every session.
    """

    def __init__(
        self,
        layers: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
        head_w: np.ndarray,
        head_b: np.ndarray,
    ):
        self._layers = []
        self._state = []
        for w_ih, w_hh, b_ih, b_hh in layers:
            H = w_hh.shape[1]
            F = w_ih.shape[1]
            perm = np.r_[0 : 2 * H, 3 * H : 4 * H, 2 * H : 3 * H]  # i f g o -> i f o g
            w = np.ascontiguousarray(np.hstack([w_ih, w_hh])[perm], dtype=np.float64)
            b = np.asarray((b_ih + b_hh)[perm], dtype=np.float64)
            z = np.zeros(F + H)  # [x, h]: the h half is this layer's hidden state
            c = np.zeros(H)
            a = np.empty(4 * H)
            tmp = np.empty(H)
            # Views made once: slicing in step() would build new view objects.
            self._layers.append(
                (
                    z[:F],
                    z[F:],
                    w,
                    z,
                    b,
                    a,
                    a[: 3 * H],
                    a[:H],
                    a[H : 2 * H],
                    a[2 * H : 3 * H],
                    a[3 * H :],
                    c,
                    tmp,
                )
            )
            self._state.append((z[F:], c))
        self._head_w = np.ascontiguousarray(head_w, dtype=np.float64)
        self._head_b = np.array(head_b, dtype=np.float64)
        self._out = np.empty(self._head_w.shape[0])
        self.n_in = self._layers[0][0].shape[0]
        self.n_out = self._out.shape[0]

    def reset(self) -> None:
        """Zero the hidden and cell state (the start of a session)."""
        for h, c in self._state:
            h[:] = 0.0
            c[:] = 0.0

    def step(self, row: np.ndarray) -> np.ndarray:
        x = row
        for zx, h, w, z, b, a, sig, i, f, o, g, c, tmp in self._layers:
            zx[:] = x
            np.matmul(w, z, out=a)
            a += b
            expit(sig, out=sig)
            np.tanh(g, out=g)
            c *= f
            np.multiply(i, g, out=tmp)
            c += tmp
            np.tanh(c, out=h)
            h *= o
            x = h
        np.matmul(self._head_w, x, out=self._out)
        self._out += self._head_b
        return self._out
