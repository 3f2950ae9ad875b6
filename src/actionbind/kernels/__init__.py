"""The fast implementations of the world models, the switch between them and the plain computation, and the
compiled CPU kernels behind the fastest one.

The model files (:mod:`actionbind.models`) hold only the plain computation. Every module with a fast form
carries a ``kernels`` attribute, set for a whole model by :func:`set_kernels`, and asks :func:`implementation`
(:mod:`actionbind.models.dispatch`) at each call site which computation runs:

* ``reference``: the original code's structure (plain Conv2d encoders, the edge list with a scatter-add, the
  key MLP as written, hard attention as K full GNN passes), kept as the twin the fast paths are tested against;
* ``eager``: the fast paths (same maths, fewer FLOPs and passes) in eager PyTorch;
* ``compiled``: the fast paths with their elementwise work fused into kernels that ``torch.compile``
  (Inductor) generates for large CPU training batches (:mod:`.edge`: the edge MLP and the patch gather;
  :mod:`.mlp`: the hidden blocks of the object, node and key MLPs; :mod:`.batchnorm`: the medium and large
  encoders' BatchNorm + activation pairs; :mod:`.factored`: the factored model's per-edge LayerNorm, ReLU and
  sum over senders). Smaller inputs, inference and CUDA stay eager.

The fast forms live in :mod:`.cswm` (the image models' encoder, attention and transition), :mod:`.bindings`
(each binding's) and :mod:`.fwm` (the factored model's). Compilation needs a C++ compiler: :func:`resolve_kernels`
probes once and falls back to eager kernels where it fails. Shapes are static, so each new batch shape compiles
once (cached on disk by Inductor).
"""

from __future__ import annotations

import functools
import warnings

import torch

from actionbind.errors import ActionbindError
from actionbind.kinds import spec_for
from actionbind.models.dispatch import fast_form, implementation, register  # noqa: F401 (the API)

KERNELS = ("reference", "eager", "compiled")
MIN_EDGES = 8192
"""Batches with fewer edges (B * K * (K - 1)) stay eager: little to gain, and every new shape compiles."""
MIN_FWM_EDGES = 2048
"""Factored-model batches with fewer edges (B * K * (K - 1)) run the per-edge work eagerly."""
MIN_MLP_ROWS = 2048
"""Smaller inputs run the MLP blocks of :mod:`.mlp` eagerly."""
MIN_PATCH_BATCH = 256
"""Smaller batches gather the small encoder's patches eagerly (same reason)."""
MIN_BN_ROWS = 65536
"""Encoder activations with fewer rows (B * H * W) run BatchNorm + activation eagerly."""
RECOMPILE_LIMIT = 64
"""Shapes and dtypes each kernel may be built for in one process. Dynamo's default (8) would, past that, run the
kernel as eager Python (about 10x slower) without an error: a process that trains at many batch sizes would
slow down silently."""

_LIMIT = "recompile_limit" if hasattr(torch._dynamo.config, "recompile_limit") else "cache_size_limit"  # older name


@functools.cache
def compiled(fn):
    """``fn`` built by Inductor for static shapes (one build per shape, dtype and constant argument, cached on
    disk), allowed :data:`RECOMPILE_LIMIT` builds."""
    kernel = torch.compile(fn, dynamic=False)

    @functools.wraps(fn)
    def run(*args):
        config = torch._dynamo.config         # set and restored by hand: config.patch cost 25 us a call, this 5
        default = getattr(config, _LIMIT)
        setattr(config, _LIMIT, RECOMPILE_LIMIT)
        try:
            return kernel(*args)
        finally:
            setattr(config, _LIMIT, default)
    return run


def _probe(x: torch.Tensor) -> torch.Tensor:
    return torch.relu(x).sum(1) * 2.0


@functools.cache
def compiled_kernels_available() -> bool:
    """Whether torch.compile can build CPU kernels here (needs a working C++ compiler); probed once."""
    try:
        compiled(_probe)(torch.randn(2, 4, 3, 8))
        return True
    except Exception as e:  # noqa: BLE001 - any compiler/toolchain failure means "use the eager path"
        warnings.warn(f"torch.compile is not usable here ({type(e).__name__}: {str(e).splitlines()[0][:200]}); "
                      "using eager kernels", stacklevel=2)
        return False


def resolve_kernels(requested: str, device: torch.device, has_compiled: bool = True) -> str:
    """The kernels actually used for ``requested`` (auto, reference, eager or compiled; see
    ``TrainConfig.kernels``); ``has_compiled``: whether the model has compiled kernels at all."""
    if requested not in ("auto", *KERNELS):
        raise ActionbindError(f"kernels must be auto, reference, eager or compiled, got {requested!r}")
    if requested in ("reference", "eager"):
        return requested
    if requested == "auto" and (device.type != "cpu" or not has_compiled):
        return "eager"
    if device.type != "cpu":
        raise ActionbindError("kernels=compiled is for CPU training; use auto or eager on CUDA")
    if not has_compiled:
        raise ActionbindError("kernels=compiled: this model has no compiled kernels; use auto or eager")
    if compiled_kernels_available():
        return "compiled"
    if requested == "compiled":
        raise ActionbindError("kernels=compiled, but torch.compile cannot build CPU kernels here "
                              "(is a C++ compiler installed?); use --kernels eager")
    return "eager"


def use_compiled(kernels: str, x: torch.Tensor, size: int, minimum: int) -> bool:
    """Whether a compiled kernel runs on ``x``: compiled kernels chosen, a CPU tensor, autograd recording (a
    training step) and ``size`` (edges, rows or images) at least ``minimum``."""
    return kernels == "compiled" and x.device.type == "cpu" and torch.is_grad_enabled() and size >= minimum


def engages(batch: int, num_slots: int, patch_encoder: bool = True, bn_pixels: int = 0) -> bool:
    """Whether a C-SWM training batch of this size reaches any compiled kernel's size threshold
    (``patch_encoder``: the encoder gathers patches, as the small one does; ``bn_pixels``: H * W of the
    activations its fused BatchNorm + activation pairs run on, 0 if it has none)."""
    return ((patch_encoder and batch >= MIN_PATCH_BATCH) or batch * num_slots >= MIN_MLP_ROWS
            or batch * num_slots * (num_slots - 1) >= MIN_EDGES or batch * bn_pixels >= MIN_BN_ROWS)


def engages_cswm(cfg, batch: int) -> bool:
    """Whether an image model of ``cfg`` (a ModelConfig) trained at ``batch`` reaches a compiled kernel's size
    threshold: the small encoder gathers patches, the medium and large run BatchNorm on full-size maps."""
    small = cfg.encoder == "small"
    return engages(batch, cfg.num_slots, small, 0 if small else cfg.image_size ** 2)


def engages_fwm(cfg, batch: int) -> bool:
    """Whether a factored model of ``cfg`` (an FWMConfig) trained at ``batch`` reaches the edge kernel's threshold."""
    K = cfg.num_slots
    return K > 1 and batch * K * (K - 1) >= MIN_FWM_EDGES


def engages_for(cfg, batch: int) -> bool:
    """Whether a model of ``cfg`` trained at ``batch`` reaches a compiled kernel's size threshold (its kind's
    ``kernels_engage``)."""
    return spec_for(cfg.kind).load("kernels_engage")(cfg, batch)


def training_kernels(requested: str, cfg, batch: int, device: torch.device) -> str:
    """The kernels a training run of model config ``cfg`` at ``batch`` uses (:func:`resolve_kernels`); ``auto``
    asks for compiled ones only where one would engage (:func:`engages_for`), so small batches never probe the
    compiler."""
    wanted = requested if requested != "auto" or engages_for(cfg, batch) else "eager"
    return resolve_kernels(wanted, device, spec_for(cfg.kind).compiled_kernels)


def fused_optimizer(kernels: str) -> bool:
    """Whether Adam runs fused (one kernel over all parameters) under ``kernels``: the reference keeps the
    original code's per-parameter Adam."""
    return kernels != "reference"


def set_kernels(model: torch.nn.Module, kernels: str) -> torch.nn.Module:
    """Switch every module of ``model`` that has a fast path to ``kernels`` (reference, eager or compiled);
    returns the model."""
    if kernels not in KERNELS:
        raise ActionbindError(f"kernels must be one of {', '.join(KERNELS)}, got {kernels!r}")
    for m in model.modules():
        if hasattr(m, "kernels"):
            m.kernels = kernels
    return model
