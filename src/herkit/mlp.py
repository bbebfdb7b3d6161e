"""The learner's MLPs on the CPU as one autograd function: oneDNN fused linear+ReLU forward,
a hand-written backward.

Same maths as ``relu(x @ W + b)`` layer by layer under PyTorch autograd (and, in bf16,
under autocast: bf16 matmuls, fp32 master weights and gradients). What it saves is
memory traffic and per-op overhead, which dominate at the learner's shapes on a CPU
(measured on this machine, one thread, 1024 x 256 bf16):

- bias and ReLU ride in the matmul (oneDNN post-ops): 123 us against 126 us for the bare
  matmul, 151 us with the bias and 275 us with bias and ReLU as separate ops;
- the ReLU backward of a bf16 activation runs on its int16 view (ReLU outputs are never
  negative, so ``y > 0`` is the same test on the bits): 60 us against 88 us;
- no autograd node per layer, no per-layer casts of activations.

Weights are stacked ``(n, in, out)`` for ``n`` ensemble members sharing one input (the
twin critics); biases ``(n, 1, out)``. The output is ``(n, batch, out)``; every layer but
the last is followed by a ReLU.
"""

from __future__ import annotations

from typing import Any

import torch

_linear_pointwise = getattr(getattr(torch.ops, "mkldnn", None), "_linear_pointwise", None)
# int views whose order matches the float's for the non-negative values a ReLU emits
_BITS = {torch.bfloat16: torch.int16, torch.float16: torch.int16, torch.float32: torch.int32}


def available() -> bool:
    """Whether this PyTorch build has oneDNN's fused linear (CPU builds with mkldnn do)."""
    return _linear_pointwise is not None and torch.backends.mkldnn.is_available()


def _relu_backward(grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    bits = _BITS[out.dtype]
    return torch.ops.aten.threshold_backward(grad.view(bits), out.view(bits), 0).view(out.dtype)


class _EnsembleMLP(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, dtype: torch.dtype, save: bool, *params: torch.Tensor) -> torch.Tensor:
        weights = [w.to(dtype) for w in params[0::2]]
        biases = [b.to(dtype) for b in params[1::2]]
        n, depth = weights[0].shape[0], len(weights)
        assert _linear_pointwise is not None, "check herkit.mlp.available() first"
        h = [x.to(dtype)] * n
        activations = [h[0]]  # layer inputs, stacked (n, batch, width) after the first
        for layer in range(depth):
            post = "relu" if layer < depth - 1 else "none"
            h = [_linear_pointwise(h[i], weights[layer][i].t(), biases[layer][i, 0], post, [], "") for i in range(n)]
            if save and layer < depth - 1:
                activations.append(torch.stack(h))
        ctx.dtype, ctx.x_dtype = dtype, x.dtype
        ctx.activations, ctx.weights = activations, weights
        return torch.stack(h)

    @staticmethod
    def backward(ctx: Any, grad_out: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        weights, acts = ctx.weights, ctx.activations
        depth = len(weights)
        need_x = ctx.needs_input_grad[0]
        need = ctx.needs_input_grad[3:]
        grads: list[torch.Tensor | None] = [None] * (2 * depth)
        g = grad_out.to(ctx.dtype)  # (n, batch, out), all members in lock step
        for layer in reversed(range(depth)):
            if layer < depth - 1:
                g = _relu_backward(g, acts[layer + 1])
            if need[2 * layer]:
                a = acts[layer]
                gw = torch.matmul(a.t(), g) if layer == 0 else torch.bmm(a.transpose(1, 2), g)
                grads[2 * layer] = gw.float()
            if need[2 * layer + 1]:
                grads[2 * layer + 1] = g.sum(1, keepdim=True).float()
            if layer > 0 or need_x:
                g = torch.bmm(g, weights[layer].transpose(1, 2))
        grad_x = g.float().sum(0).to(ctx.x_dtype) if need_x else None
        return (grad_x, None, None, *grads)


def ensemble_mlp(
    x: torch.Tensor, weights: list[torch.Tensor], biases: list[torch.Tensor], dtype: torch.dtype
) -> torch.Tensor:
    """``(n, batch, out)``: each member's MLP on ``x`` (batch, in), matmuls in ``dtype``.

    Parameters keep their own dtype (fp32 masters); their gradients come back in it.
    """
    params: list[torch.Tensor] = []
    for w, b in zip(weights, biases, strict=True):
        params += [w, b]
    return _EnsembleMLP.apply(x, dtype, torch.is_grad_enabled(), *params)
