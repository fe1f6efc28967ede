"""The leaky echo-state reservoir of the CESN (docs/model.md#reservoir [A13]).

``X[k+1] = (1 − β) X[k] + tanh(Win Θ[k] + Wd X[k] + Wfb y[k] + υ)``: Jaeger et al. 2007's
discrete leaky form (the paper prints it as an ODE, which is unstable if read so). One update per
control period, so the reservoir's memory is counted in samples. Weights are drawn from a seed;
``Wd`` is scaled so that its largest singular value is ``wd_scale · β < β``, which makes the map
``X ↦ X[k+1]`` a contraction with constant ``(1 − β) + σmax(Wd) < 1`` (the echo-state property).

Weight distributions are not given in the paper; ours (docs/model.md#reservoir): ``Win``, ``Wd`` uniform
on [−1, 1], ``Wfb`` uniform on [−0.1, 0.1] (the readout ``y`` is a torque-scale signal; unit
feedback saturates the reservoir), bias ``υ = 0.001 Wfb`` (docs/model.md#cesn).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nsmooth_envs.compiled import jit_inline
from nsmooth_envs.vmath import vtanh

__all__ = ["EchoStateReservoir", "ReservoirWeights", "reservoir_step"]


@jit_inline
def reservoir_step(x, theta, y, w_in_t, w_d_t, w_fb, bias, leak, scratch):
    """Advance one reservoir state ``x (N,)`` in place with input ``theta (nc,)`` and the
    previous readout ``y``; ``scratch (N,)`` is overwritten.

    Takes the *transposed* weights (``w_in_t = Winᵀ (nc, N)``, ``w_d_t = Wdᵀ (N, N)``) so that
    every inner loop runs along contiguous memory with no reduction (it vectorises, and each
    pre-activation sums its terms in the same order whatever the batch).
    """
    n = x.shape[0]
    for i in range(n):
        scratch[i] = w_fb[i] * y + bias[i]
    for k in range(theta.shape[0]):
        t = theta[k]
        for i in range(n):
            scratch[i] += w_in_t[k, i] * t
    for m in range(n):
        xm = x[m]
        for i in range(n):
            scratch[i] += w_d_t[m, i] * xm
    for i in range(n):
        x[i] = (1.0 - leak) * x[i] + vtanh(scratch[i])  # call-free: the loop vectorizes


@dataclass(frozen=True)
class ReservoirWeights:
    """Fixed random weights of one reservoir (arrays are read-only)."""

    w_in: np.ndarray  # (N, nc)
    w_d: np.ndarray  # (N, N)
    w_fb: np.ndarray  # (N,)
    bias: np.ndarray  # (N,)

    @property
    def w_in_t(self) -> np.ndarray:
        """Winᵀ, contiguous (what :func:`reservoir_step` takes)."""
        return np.ascontiguousarray(self.w_in.T)

    @property
    def w_d_t(self) -> np.ndarray:
        """Wdᵀ, contiguous."""
        return np.ascontiguousarray(self.w_d.T)


class EchoStateReservoir:
    """The fixed random weights of one leaky reservoir, drawn from a seed (:attr:`weights`);
    its state map is :func:`reservoir_step`.

    :param n_inputs: input dimension (the CMAC's ``nc``)
    :param size: reservoir size N (docs/model.md#reservoir: 20)
    :param leak: β (docs/model.md#reservoir: 0.7)
    :param wd_scale: ``σmax(Wd) = wd_scale · β``; must be in (0, 1) for the echo-state property
    :param seed: seed of the weights (anything :func:`numpy.random.default_rng` takes; the DSC
        uses ``[reservoir_seed, joint, step]``)
    """

    def __init__(
        self,
        n_inputs: int,
        size: int = 20,
        leak: float = 0.7,
        wd_scale: float = 0.9,
        seed: int | Sequence[int] = 0,
    ) -> None:
        if not 0.0 < leak <= 1.0:
            raise ValueError(f"leak β must be in (0, 1], got {leak}")
        if not 0.0 < wd_scale < 1.0:
            raise ValueError(f"wd_scale must be in (0, 1) for the echo-state property, got {wd_scale}")
        if size < 1 or n_inputs < 1:
            raise ValueError(f"size and n_inputs must be >= 1, got {size}, {n_inputs}")
        self.size, self.leak, self.n_inputs = int(size), float(leak), int(n_inputs)
        rng = np.random.default_rng(seed)
        w_in = rng.uniform(-1.0, 1.0, (size, n_inputs))
        w_d = rng.uniform(-1.0, 1.0, (size, size))
        w_d *= wd_scale * leak / np.linalg.norm(w_d, 2)
        w_fb = rng.uniform(-0.1, 0.1, size)
        arrays = [np.ascontiguousarray(a) for a in (w_in, w_d, w_fb, 1e-3 * w_fb)]
        for a in arrays:
            a.setflags(write=False)
        self.weights = ReservoirWeights(*arrays)

    @property
    def contraction(self) -> float:
        """Lipschitz constant ``(1 − β) + σmax(Wd)`` of the state map (< 1: echo-state property)."""
        return (1.0 - self.leak) + float(np.linalg.norm(self.weights.w_d, 2))
