"""The flow-matching maths core (SPEC section 2), apart from any training loop.

Conventions (kept here, in one place):

- Path: ``x ~ N(0, I)`` in normalised label space, ``t in [0, 1]``, ``x_t = (1 - t) x + t y``;
  target velocity ``v* = y - x``.
- Loss (fast FM): ``L = E_t ||v(x_t, t | c) - (y - x)||^2 + alpha * E ||y - y_hat||^2`` with the
  one-step jump ``y_hat = x + v(x, t=0 | c)``. The paper writes ``x + v(x, 1)``, meaning the
  displacement over the whole interval; we evaluate the field at the path's START, ``t = 0``,
  where its input really is ``x`` (SPEC). ``alpha = 0`` is plain flow matching.
- Squared norms are averaged over the trajectory's elements (``||a||^2 / (T_p * 4)``) and over the
  batch, so the loss scale does not depend on T_p; this is the paper's norm up to a constant.
- ``t`` is drawn logit-normal: ``sigmoid(N(0, 1))``.
- Inference: Euler with ``T`` steps at ``t_i = i / T``: ``x_{i+1} = x_i + (1/T) v(x_i, t_i)``.
  ``T = 1`` is exactly the one-step jump.

A velocity field is any callable ``v(x, t) -> Tensor`` with ``x`` ``[B, T_p, 4]`` and ``t`` ``[B]``
(the condition is bound inside the callable).
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

VelocityFn = Callable[[Tensor, Tensor], Tensor]

#: where the one-step jump evaluates the field (see module docstring)
JUMP_T = 0.0


def interpolate(x: Tensor, y: Tensor, t: Tensor) -> Tensor:
    """``x_t = (1 - t) x + t y``; ``t`` has shape ``[B]``."""
    tt = t.view(-1, *([1] * (x.dim() - 1)))
    return (1.0 - tt) * x + tt * y


def target_velocity(x: Tensor, y: Tensor) -> Tensor:
    """``v* = y - x`` (constant along the straight path)."""
    return y - x


def sample_t(n: int, generator: torch.Generator | None = None, device=None, loc: float = 0.0,
             scale: float = 1.0) -> Tensor:
    """Logit-normal times: ``sigmoid(N(loc, scale^2))``, shape ``[n]``."""
    z = torch.randn(n, generator=generator, device=device) * scale + loc
    return torch.sigmoid(z)


def sq_norm(a: Tensor, weight: Tensor | None = None) -> Tensor:
    """Per-sample squared norm averaged over elements: ``||a||^2 / numel(a[0])``, shape ``[B]``;
    with ``weight`` (broadcast to ``a[0]``, mean 1) each element's square is weighed."""
    sq = a.pow(2) if weight is None else a.pow(2) * weight
    return sq.flatten(1).mean(1)


def one_step(v: VelocityFn, x: Tensor) -> Tensor:
    """The one-step jump ``y_hat = x + v(x, t=0)``."""
    t = torch.full((x.shape[0],), JUMP_T, dtype=x.dtype, device=x.device)
    return x + v(x, t)


def euler(v: VelocityFn, x: Tensor, steps: int) -> Tensor:
    """Euler integration from ``t=0`` to ``1`` with ``steps`` steps at ``t_i = i / steps``."""
    if steps < 1:
        raise ValueError(f"Euler needs steps >= 1, got {steps}")
    h = 1.0 / steps
    for i in range(steps):
        t = torch.full((x.shape[0],), i * h, dtype=x.dtype, device=x.device)
        x = x + h * v(x, t)
    return x


def fastfm_loss(v_pair: Callable[[Tensor, Tensor, Tensor, Tensor], tuple[Tensor, Tensor | None]],
                x: Tensor, y: Tensor, t: Tensor, alpha: float,
                weight: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """The fast-FM loss of SPEC section 2 for given noise ``x``, targets ``y`` and times ``t``.

    ``v_pair(x_t, t, x, t0)`` returns the field at ``(x_t, t)`` and, if ``alpha > 0``, at
    ``(x, t0 = 0)`` (``None`` otherwise): one call, so a model can share its condition encoding
    (t in the decoder) or batch both evaluations together (t in the encoder).
    ``weight``: optional element weights of both squared norms (:func:`sq_norm`).
    Returns ``(loss, fm_term, onestep_term)``, each a scalar.
    """
    xt = interpolate(x, y, t)
    t0 = torch.full_like(t, JUMP_T)
    v_t, v_0 = v_pair(xt, t, x, t0 if alpha > 0 else None)
    fm = sq_norm(v_t - target_velocity(x, y), weight).mean()
    if alpha > 0:
        y_hat = x + v_0
        os_ = sq_norm(y - y_hat, weight).mean()
    else:
        os_ = torch.zeros((), dtype=x.dtype, device=x.device)
    return fm + alpha * os_, fm, os_


def fastfm_loss_x(x_pair: Callable[[Tensor, Tensor, Tensor, Tensor], tuple[Tensor, Tensor | None]],
                  x: Tensor, y: Tensor, t: Tensor, alpha: float,
                  weight: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """The fast-FM loss with an x-predicting network (``x_hat(x_t, t | c)`` estimates ``y``).

    The field is ``v = (x_hat - x_t) / (1 - t)``, so ``||v - (y - x)||^2 = ||x_hat - y||^2 /
    (1 - t)^2``; we drop the ``1 / (1 - t)^2`` weight (it explodes near ``t = 1``) and regress
    ``x_hat`` on ``y`` at every ``t``: ``L = E_t ||x_hat(x_t, t) - y||^2 + alpha ||x_hat(x, 0) - y||^2``,
    where the one-step jump ``x + v(x, 0)`` is ``x_hat(x, 0)`` exactly. ``weight`` as in
    :func:`fastfm_loss`.
    Returns ``(loss, fm_term, onestep_term, one_step_prediction or None)``.
    """
    xt = interpolate(x, y, t)
    t0 = torch.full_like(t, JUMP_T)
    o_t, o_0 = x_pair(xt, t, x, t0 if alpha > 0 else None)
    fm = sq_norm(o_t - y, weight).mean()
    if alpha > 0:
        os_ = sq_norm(y - o_0, weight).mean()
    else:
        os_ = torch.zeros((), dtype=x.dtype, device=x.device)
    return fm + alpha * os_, fm, os_, o_0
