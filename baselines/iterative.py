"""Iterative solvers of the linear NLOS model ``A x = b`` that need only ``A`` and ``A^T``.

- :func:`cgls`: conjugate gradients on the normal equations with Tikhonov damping,
  ``min ||A x - b||^2 + damp ||x||^2`` (Hestenes & Stiefel 1952; the CGLS form of Björck,
  *Numerical Methods for Least Squares Problems*, 1996, sec. 7.4). The objective decreases
  monotonically (CG minimises the quadratic over growing Krylov spaces); with ``damp = 0``
  so does the residual ``||b - A x||``.
- :func:`sart`: the simultaneous algebraic reconstruction technique (Andersen & Kak 1984;
  used for time-resolved tomography by Wu et al. 2014): ``x += relax V^-1 A^T W^-1
  (b - A x)`` with ``W``, ``V`` the row and column sums of a non-negative ``A``, projected
  on ``x >= 0``. It converges to a ``W``-weighted least-squares solution; its residual is
  not monotone in general, but decreases in practice for ``relax <= 1`` (documented per
  iteration in the history).
- :func:`admm`: the alternating direction method of multipliers (Boyd et al. 2011) for
  ``min 1/2 ||A x - b||^2 + l1 ||x||_1 + tv TV3(x)`` subject to ``x >= 0`` (the sparsity
  and total-variation priors of Heide et al. 2014 and of the LCT paper's iterative variant),
  with ``TV3`` the isotropic 3-D total variation of forward differences. The ``x``-update
  ``(A^T A + rho (I + D^T D)) x = ...`` is solved by ``inner`` CG steps warm-started from
  the previous ``x``. Neither its objective nor its residual is monotone; the history
  records the data residual, the objective and the primal residual ``||x - z|| + ||D x -
  w||`` (which goes to 0 at convergence).

Every solver is batched (the leading axis of ``b`` is the batch; scalars are per item),
returns ``(x, SolveInfo)`` and stops after ``iterations`` steps or when its stopping rule
falls below ``tol`` for every item (``tol=None``: always the full count, with no
data-dependent control flow, so the iteration can be unrolled and differentiated with
``torch.autograd``: no in-place updates of tensors that need gradients).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from baselines.linear import LinearOperator

Op = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class SolveInfo:
    """History of a solve (one value per iteration, item 0 of the batch, floats).

    Attributes
    ----------
    residual : list of float
        Relative data residual ``||b - A x|| / ||b||`` after each iteration (entry 0: at the
        start).
    objective : list of float
        The solver's objective after each iteration (entry 0: at the start).
    stop : list of float
        The stopping quantity after each iteration (CGLS: relative normal-equation residual
        ``||A^T (b - A x) - damp x|| / ||A^T b||``; SART: relative change of ``x``; ADMM:
        relative primal residual).
    iterations : int
        Iterations done.
    converged : bool
        The stopping quantity fell below ``tol``.
    """

    residual: list[float] = field(default_factory=list)
    objective: list[float] = field(default_factory=list)
    stop: list[float] = field(default_factory=list)
    iterations: int = 0
    converged: bool = False


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-item inner products ``(B,)``."""
    return (a * b).flatten(1).sum(1)


def _bc(s: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Per-item scalars ``(B,)`` shaped to broadcast against ``like``."""
    return s.view(-1, *([1] * (like.ndim - 1)))


def _norm(a: torch.Tensor) -> torch.Tensor:
    return _dot(a, a).clamp_min(0).sqrt()


def _f(t: torch.Tensor) -> float:
    return float(t.flatten()[0].detach())


def _check(b: torch.Tensor, iterations: int, tol) -> None:
    if b.ndim < 2:
        raise ValueError(f"b: expected a batch (B, ...), got shape {tuple(b.shape)}")
    if int(iterations) != iterations or iterations < 1:
        raise ValueError(f"iterations: expected a positive integer, got {iterations}")
    if tol is not None and not tol >= 0:
        raise ValueError(f"tol: expected >= 0 or None, got {tol}")


def cgls(A: Op, At: Op, b: torch.Tensor, x0: torch.Tensor | None = None, *,
         damp: float = 0.0, iterations: int = 50, tol: float | None = 1e-4
         ) -> tuple[torch.Tensor, SolveInfo]:
    """Damped least squares by CGLS: ``min_x ||A x - b||^2 + damp ||x||^2``.

    Parameters
    ----------
    A, At : callable
        The operator and its exact adjoint (batched: ``A(x)`` has ``b``'s shape).
    b : torch.Tensor
        ``(B, ...)`` data.
    x0 : torch.Tensor, optional
        Warm start (default zeros, shaped like ``At(b)``).
    damp : float
        Tikhonov weight ``>= 0``.
    iterations : int
        Most iterations.
    tol : float or None
        Stop when ``||A^T r - damp x|| / ||A^T b|| < tol`` for every item.

    Returns
    -------
    (torch.Tensor, SolveInfo)
    """
    _check(b, iterations, tol)
    if damp < 0:
        raise ValueError(f"damp: expected >= 0, got {damp}")
    atb = At(b)
    x = torch.zeros_like(atb) if x0 is None else x0
    r = b - A(x) if x0 is not None else b
    s = At(r) - damp * x
    p = s
    gamma = _dot(s, s)
    tiny = torch.finfo(b.dtype).tiny
    bnorm = _norm(b).clamp_min(tiny)
    s0 = _norm(atb).clamp_min(tiny)
    info = SolveInfo()

    def record(x, r, s) -> torch.Tensor:
        stop = _norm(s) / s0
        info.residual.append(_f(_norm(r) / bnorm))
        info.objective.append(_f(_dot(r, r) + damp * _dot(x, x)))
        info.stop.append(_f(stop))
        return stop

    record(x, r, s)
    for _ in range(int(iterations)):
        q = A(p)
        delta = _dot(q, q) + damp * _dot(p, p)
        alpha = gamma / delta.clamp_min(tiny)
        alpha = torch.where(delta > tiny, alpha, torch.zeros_like(alpha))
        x = x + _bc(alpha, p) * p
        r = r - _bc(alpha, q) * q
        s = At(r) - damp * x
        gamma_new = _dot(s, s)
        beta = torch.where(gamma > tiny, gamma_new / gamma.clamp_min(tiny),
                           torch.zeros_like(gamma))
        p = s + _bc(beta, p) * p
        gamma = gamma_new
        info.iterations += 1
        stop = record(x, r, s)
        if tol is not None and bool((stop < tol).all()):
            info.converged = True
            break
    return x, info


def sart(A: Op, At: Op, b: torch.Tensor, x0: torch.Tensor | None = None, *,
         relax: float = 1.0, iterations: int = 50, tol: float | None = 1e-4,
         nonneg: bool = True) -> tuple[torch.Tensor, SolveInfo]:
    """SART for a non-negative operator: ``x += relax V^-1 A^T (W^-1 (b - A x))``.

    ``W = A 1`` (row sums) and ``V = A^T 1`` (column sums), each computed once with one
    application; rows and columns with zero sum are left alone.

    Parameters
    ----------
    A, At : callable
        A non-negative operator and its adjoint.
    b : torch.Tensor
        ``(B, ...)`` data.
    x0 : torch.Tensor, optional
        Warm start (default zeros).
    relax : float
        Relaxation in ``(0, 2)``.
    iterations : int
        Most iterations.
    tol : float or None
        Stop when ``||x_k - x_{k-1}|| / ||x_k|| < tol`` for every item.
    nonneg : bool
        Project on ``x >= 0`` after each step.
    """
    _check(b, iterations, tol)
    if not 0 < relax < 2:
        raise ValueError(f"relax: expected a value in (0, 2), got {relax}")
    tiny = torch.finfo(b.dtype).tiny
    v = At(torch.ones_like(b[:1]))  # column sums, shaped like x
    ones_x = torch.ones_like(v)
    w = A(ones_x)
    winv = torch.where(w > 0, 1.0 / w.clamp_min(tiny), torch.zeros_like(w))
    vinv = torch.where(v > 0, 1.0 / v.clamp_min(tiny), torch.zeros_like(v))
    x = torch.zeros_like(ones_x.expand(b.shape[0], *ones_x.shape[1:])) if x0 is None else x0
    bnorm = _norm(b).clamp_min(tiny)
    info = SolveInfo()
    r = b - A(x)
    info.residual.append(_f(_norm(r) / bnorm))
    info.objective.append(_f(_dot(r, r)))
    info.stop.append(1.0)
    for _ in range(int(iterations)):
        x_new = x + relax * vinv * At(winv * r)
        if nonneg:
            x_new = x_new.clamp_min(0)
        change = _norm(x_new - x) / _norm(x_new).clamp_min(tiny)
        x = x_new
        r = b - A(x)
        info.iterations += 1
        info.residual.append(_f(_norm(r) / bnorm))
        info.objective.append(_f(_dot(r, r)))
        info.stop.append(_f(change))
        if tol is not None and bool((change < tol).all()):
            info.converged = True
            break
    return x, info


def largest_eigenvalue(AtA: Op, v: torch.Tensor, iterations: int) -> float:
    """Power iteration for the largest eigenvalue of a symmetric positive semi-definite
    operator (``A^T A``: ``||A||^2``), from the start vector ``v``; no gradients."""
    lam = 1.0
    with torch.no_grad():
        for _ in range(int(iterations)):
            w = AtA(v)
            lam = float(w.norm())
            v = w / max(lam, 1e-300)
    return lam


# ---------------------------------------------------------------------- total variation
def grad3(x: torch.Tensor) -> torch.Tensor:
    """Forward differences along the last three axes (zero at the far edge):
    ``(B, D, H, W) -> (B, 3, D, H, W)``."""
    gz = torch.cat([x[..., 1:, :, :] - x[..., :-1, :, :],
                    torch.zeros_like(x[..., :1, :, :])], dim=-3)
    gy = torch.cat([x[..., 1:, :] - x[..., :-1, :], torch.zeros_like(x[..., :1, :])], dim=-2)
    gx = torch.cat([x[..., 1:] - x[..., :-1], torch.zeros_like(x[..., :1])], dim=-1)
    return torch.stack([gz, gy, gx], dim=1)


def grad3_adjoint(g: torch.Tensor) -> torch.Tensor:
    """Exact adjoint of :func:`grad3`: ``(B, 3, D, H, W) -> (B, D, H, W)``."""

    def back(d: torch.Tensor, axis: int) -> torch.Tensor:
        # adjoint of x -> [x[1:] - x[:-1], 0]: -d_0, d_{i-1} - d_i, ..., d_{n-2}
        n = d.shape[axis]
        if n == 1:
            return torch.zeros_like(d)
        inner = d.narrow(axis, 0, n - 1)  # the differences (the last entry is 0 by design)
        pad = torch.zeros_like(d.narrow(axis, 0, 1))
        return torch.cat([pad, inner], dim=axis) - torch.cat([inner, pad], dim=axis)

    return back(g[:, 0], -3) + back(g[:, 1], -2) + back(g[:, 2], -1)


def tv3(x: torch.Tensor) -> torch.Tensor:
    """Isotropic 3-D total variation per item ``(B,)``."""
    return grad3(x).pow(2).sum(1).add(1e-30).sqrt().flatten(1).sum(1)


def shrink_iso(g: torch.Tensor, t: float) -> torch.Tensor:
    """Proximal map of ``t sum |g|_2`` over the component axis 1 (group soft threshold)."""
    mag = g.pow(2).sum(1, keepdim=True).add(1e-30).sqrt()
    return g * (1 - t / mag).clamp_min(0)


def admm(A: Op, At: Op, b: torch.Tensor, x0: torch.Tensor | None = None, *,
         l1: float = 1e-3, tv: float = 1e-3, rho: float = 1.0, iterations: int = 30,
         inner: int = 4, tol: float | None = 1e-3, nonneg: bool = True
         ) -> tuple[torch.Tensor, SolveInfo]:
    """ADMM for ``min 1/2 ||A x - b||^2 + l1 ||x||_1 + tv TV3(x)``, ``x >= 0``.

    Splitting ``z = x`` (non-negativity and L1: a one-sided soft threshold) and ``w = D x``
    (isotropic TV: a group soft threshold), scaled duals ``u``, ``v``. ``x`` has shape
    ``(B, D, H, W)`` (the last three axes are the volume's).

    Parameters
    ----------
    A, At : callable
        The operator and its adjoint.
    b : torch.Tensor
        ``(B, ...)`` data.
    x0 : torch.Tensor, optional
        Warm start (default zeros).
    l1, tv : float
        Prior weights (relative to the data's scale: normalise ``b`` first).
    rho : float
        Penalty parameter.
    iterations : int
        Most ADMM iterations.
    inner : int
        CG steps per ``x``-update.
    tol : float or None
        Stop when the relative primal residual ``(||x - z|| + ||D x - w||) / ||x||`` falls
        below ``tol`` for every item.
    nonneg : bool
        Constrain ``x >= 0``.
    """
    _check(b, iterations, tol)
    if l1 < 0 or tv < 0 or not rho > 0:
        raise ValueError(f"expected l1 >= 0, tv >= 0, rho > 0; got {l1}, {tv}, {rho}")
    tiny = torch.finfo(b.dtype).tiny
    atb = At(b)
    x = torch.zeros_like(atb) if x0 is None else x0
    if x.ndim != 4:
        raise ValueError(f"x: admm needs (B, D, H, W) volumes, got {tuple(x.shape)}")
    z, w = x, grad3(x)
    u, v = torch.zeros_like(x), torch.zeros_like(w)
    bnorm = _norm(b).clamp_min(tiny)
    info = SolveInfo()

    def objective(x):
        r = A(x) - b
        return r, 0.5 * _dot(r, r) + l1 * x.abs().flatten(1).sum(1) + tv * tv3(x)

    def normal(y):  # (A^T A + rho (I + D^T D)) y
        return At(A(y)) + rho * (y + grad3_adjoint(grad3(y)))

    r, obj = objective(x)
    info.residual.append(_f(_norm(r) / bnorm))
    info.objective.append(_f(obj))
    info.stop.append(1.0)
    for _ in range(int(iterations)):
        rhs = atb + rho * ((z - u) + grad3_adjoint(w - v))
        # CG on the SPD x-update, warm-started at the current x
        res = rhs - normal(x)
        p, gam = res, _dot(res, res)
        for _ in range(int(inner)):
            q = normal(p)
            den = _dot(p, q)
            a = torch.where(den > tiny, gam / den.clamp_min(tiny), torch.zeros_like(den))
            x = x + _bc(a, p) * p
            res = res - _bc(a, q) * q
            gam_new = _dot(res, res)
            p = res + _bc(torch.where(gam > tiny, gam_new / gam.clamp_min(tiny),
                                      torch.zeros_like(gam)), p) * p
            gam = gam_new
        gx = grad3(x)
        xu = x + u  # prox of l1 |z| (+ z >= 0): a (one-sided) soft threshold
        z = (xu - l1 / rho).clamp_min(0) if nonneg else torch.sign(xu) * (
            xu.abs() - l1 / rho).clamp_min(0)
        w = shrink_iso(gx + v, tv / rho)
        u = u + x - z
        v = v + gx - w
        primal = (_norm(x - z) + _norm(gx - w)) / _norm(x).clamp_min(tiny)
        info.iterations += 1
        r, obj = objective(z)
        info.residual.append(_f(_norm(r) / bnorm))
        info.objective.append(_f(obj))
        info.stop.append(_f(primal))
        if tol is not None and bool((primal < tol).all()):
            info.converged = True
            break
    return z, info


class Gradient3D(LinearOperator):
    """:func:`grad3` as a linear operator (the 3-D total variation's differences):
    ``(B, D, H, W) -> (B, 3, D, H, W)``, adjoint :func:`grad3_adjoint`."""

    def __init__(self, shape: tuple[int, int, int]):
        self.shape = tuple(int(n) for n in shape)

    @property
    def in_shape(self) -> tuple[int, ...]:
        return self.shape

    @property
    def out_shape(self) -> tuple[int, ...]:
        return (3, *self.shape)

    def A(self, x: torch.Tensor) -> torch.Tensor:
        return grad3(x)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:
        return grad3_adjoint(y)
