"""The world models' settings: the image world model of the grid worlds and Atari, the factored pick-and-place model.

The kind tag of each class is how ``actionbind.kinds`` finds a model's description; its bindings are registered
there too, so a new binding needs no change here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from actionbind.errors import ActionbindError
from actionbind.kinds import binding_names
from actionbind.validation import choice, positive

EncoderKind = Literal["small", "medium", "large"]


@dataclass(frozen=True)
class ModelConfig:
    """The image world model of the grid worlds and Atari (C-SWM with an action binding)."""

    kind: Literal["cswm"] = "cswm"
    """Model kind tag (its spec: ``actionbind.kinds.KINDS``)."""
    binding: str = "hard"
    """How the action reaches the slots: copy (C-SWM baseline), indexed (object-indexed), soft or hard
    attention; any binding registered for cswm models is accepted (actionbind.kinds.register_binding)."""
    encoder: EncoderKind = "small"
    """Object extractor: small (Shapes), medium (Atari), large (Cubes)."""
    in_channels: int = 3
    """Image channels of one observation (3 for the grid worlds, 6 for two stacked Atari frames)."""
    image_size: int = 50
    """Side length of the square observation."""
    num_slots: int = 5
    """K, the number of object slots."""
    embed_dim: int = 2
    """D, the size of each slot embedding."""
    action_dim: int = 14
    """A, the size of the action vector fed to the model (14 position-based; 20 indexed; 6 Atari one-hot)."""
    hidden: int = 512
    """Hidden width of the object MLP, the GNN and the attention MLPs."""
    cnn_hidden: int = 32
    """Channels of the object-extractor CNN."""
    value_dim: int = 512
    """Output size of the soft-attention value MLP (the per-slot action size of the soft GNN)."""
    keep_unused_value: bool = False
    """Hard attention: build the value MLP the original code builds but never uses (parameter-count parity)."""

    def __post_init__(self):
        choice(self, "binding", binding_names(self.kind), prefix="model.")
        if self.encoder not in ("small", "medium", "large"):
            raise ActionbindError(f"model.encoder must be small, medium or large, got {self.encoder!r}")
        if self.binding == "indexed" and self.action_dim != 4 * self.num_slots:
            raise ActionbindError(f"indexed binding needs action_dim = 4*num_slots = {4 * self.num_slots}, "
                                  f"got {self.action_dim}")
        positive(self, "in_channels", "image_size", "num_slots", "embed_dim", "action_dim", "hidden", "cnn_hidden",
                 "value_dim", prefix="model.")
        patch = {"small": 10, "medium": 5, "large": 1}[self.encoder]
        if self.image_size % patch:
            raise ActionbindError(f"--model.image-size must be a multiple of {patch} for the {self.encoder} encoder, "
                                  f"got {self.image_size}")


@dataclass(frozen=True)
class FWMConfig:
    """The factored world model of the pick-and-place benchmark (``docs/protocol.md``, pick and place)."""

    kind: Literal["fwm"] = "fwm"
    """Model kind tag (its spec: ``actionbind.kinds.KINDS``)."""
    binding: str = "copy"
    """copy: the action goes to every slot (the paper's Fig. 1 baseline); soft: soft action attention; any
    binding registered for fwm models is accepted (actionbind.kinds.register_binding)."""
    layers: int = 1
    """L, the number of residual GNN layers with separate weights (the paper sweeps 1-4)."""
    embed_dim: int = 8
    """Dz, the size of each object latent (a [D] choice; sweep 4, 8, 16, 32)."""
    num_slots: int = 6
    """K, the number of objects (six cubes)."""
    in_channels: int = 14
    """Channels of one object's crop (RGB + 4 coordinate channels, two views)."""
    crop_size: int = 18
    """Side length of an object crop; the encoder's convs take 18 to 1 px."""
    action_type_bit: bool = False
    """Append the pick/place bit to the normalised (x, y) (Da = 3 instead of 2)."""
    hidden: int = 512
    """Hidden width of the FC head, the GNN MLPs and the attention MLPs."""
    edge_dim: int = 512
    """Output size of the edge MLP."""
    value_dim: int = 512
    """Soft attention: size of the value MLP's output, the per-slot action of the node MLP."""
    edge_actions: bool = False
    """Feed the raw action to the edge MLP too (FWM's default; off in the paper's binding experiment)."""
    attention_per_layer: bool = False
    """Soft attention: recompute alpha from y_{l-1} in every layer instead of once from z per transition."""
    xavier_init: bool = False
    """Xavier-uniform conv weights (zero bias) instead of PyTorch's defaults."""

    @property
    def action_dim(self) -> int:
        return 3 if self.action_type_bit else 2

    def __post_init__(self):
        choice(self, "binding", binding_names(self.kind), prefix="model.")
        positive(self, "layers", "embed_dim", "num_slots", "in_channels", "hidden", "edge_dim", "value_dim",
                 prefix="model.")
        if self.crop_size != 18:
            raise ActionbindError(f"--model.crop-size must be 18 (the encoder's convs take 18 px to 1), "
                                  f"got {self.crop_size}")
