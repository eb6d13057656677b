"""The linear-operator interface every forward model of the package implements.

As deepinv's ``LinearPhysics``: :meth:`LinearOperator.A` and its exact adjoint
:meth:`LinearOperator.A_adjoint` on batched tensors, the per-item shapes they map between
(:attr:`in_shape`, :attr:`out_shape`) and an estimate of the operator norm
(:meth:`LinearOperator.norm`, power iteration on ``A^T A`` unless an operator knows a
bound). The operators: :class:`baselines.forward.ThreeBounceOperator` (the three-bounce
model), :class:`baselines.lct.LCT` (its light-cone model ``A`` between depth planes and the
time window), and the solvers' :class:`baselines.iterative_methods.LightConeOperator` and
:class:`~baselines.iterative_methods.VoxelOperator`. One parametrised test checks every one
of them for adjointness (dot products) and float64 gradients (``tests/test_operators.py``).
"""

from __future__ import annotations

import math

import torch


class LinearOperator:
    """A linear map ``A: (B, *in_shape) -> (B, *out_shape)`` with its exact adjoint.

    Subclasses define :meth:`A`, :meth:`A_adjoint`, :attr:`in_shape` and :attr:`out_shape`;
    they are ``nn.Module`` s as well (this class holds no state of its own, except the
    cache of :meth:`norm`).
    """

    def A(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, *in_shape) -> (B, *out_shape)``."""
        raise NotImplementedError

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:
        """``(B, *out_shape) -> (B, *in_shape)``: the exact adjoint of :meth:`A`."""
        raise NotImplementedError

    @property
    def in_shape(self) -> tuple[int, ...]:
        """Per-item shape of :meth:`A`'s input."""
        raise NotImplementedError

    @property
    def out_shape(self) -> tuple[int, ...]:
        """Per-item shape of :meth:`A`'s output."""
        raise NotImplementedError

    def A_normal(self, x: torch.Tensor) -> torch.Tensor:
        """``A^T A x``."""
        return self.A_adjoint(self.A(x))

    def norm(self, dtype=torch.float64, iters: int = 15) -> float:
        """``||A||`` (the largest singular value) by ``iters`` power iterations on
        ``A^T A`` from a seeded random start, cached per dtype."""
        from baselines.iterative import largest_eigenvalue

        cache = self.__dict__.setdefault("_norm_cache", {})
        key = (str(dtype), int(iters))
        if key not in cache:
            g = torch.Generator().manual_seed(0)
            v = torch.rand(1, *self.in_shape, generator=g, dtype=torch.float64)
            cache[key] = math.sqrt(largest_eigenvalue(self.A_normal, v.to(dtype), iters))
        return cache[key]
