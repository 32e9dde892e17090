"""Pretrained frame encoders from a local path, in place of the embedded CNN.

``EvaluatorConfig.backbone`` names one:

* ``hf:<directory>`` - any Hugging Face ``transformers`` vision model saved with
  ``save_pretrained`` (a ViT, DINOv2, SigLIP vision tower, ...), loaded with
  ``local_files_only=True``; its pooled output (or the mean of its last hidden states) is
  projected to ``frame_dim``. Frames are resized to the model's ``image_size`` and normalized
  with ImageNet statistics unless the directory's ``preprocessor_config.json`` says otherwise.

The backbone's own weights are frozen in the ``general`` stage unless the config asks
otherwise; task adaptation puts LoRA adapters on its linear layers (:mod:`.stages`).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional

from fierce_data.errors import FierceError


class BackboneError(FierceError, ValueError):
    """A backbone spec that cannot be loaded."""


class HuggingFaceFrameEncoder(nn.Module):
    def __init__(self, directory: Path, out_dim: int):
        super().__init__()
        from transformers import AutoConfig, AutoModel

        if not (directory / "config.json").exists():
            raise BackboneError(
                f"{directory}: no config.json (save the model with save_pretrained)"
            )
        config = AutoConfig.from_pretrained(directory, local_files_only=True)
        vision = getattr(config, "vision_config", None)
        self.model = AutoModel.from_pretrained(directory, local_files_only=True)
        if vision is not None and hasattr(self.model, "vision_model"):
            self.model, config = self.model.vision_model, vision
        self.image_size = int(getattr(config, "image_size", 224))
        mean, std = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]
        preprocessor = directory / "preprocessor_config.json"
        if preprocessor.exists():
            data = json.loads(preprocessor.read_text())
            mean, std = data.get("image_mean", mean), data.get("image_std", std)
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)
        self.head = nn.Linear(int(config.hidden_size), out_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.shape[-1] != self.image_size:
            images = functional.interpolate(
                images,
                size=(self.image_size, self.image_size),
                mode="bilinear",
                align_corners=False,
            )
        output = self.model(pixel_values=(images - self.mean) / self.std)
        pooled = getattr(output, "pooler_output", None)
        if pooled is None:
            pooled = output.last_hidden_state.mean(dim=1)
        return self.head(pooled)


def pretrained_frame_encoder(spec: str, out_dim: int) -> nn.Module:
    kind, _, location = spec.partition(":")
    if kind == "hf" and location:
        return HuggingFaceFrameEncoder(Path(location), out_dim)
    raise BackboneError(f"backbone {spec!r}: use 'cnn' or 'hf:<directory of a saved model>'")
