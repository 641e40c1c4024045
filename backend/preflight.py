"""What `rag3dsg map`, `build` and `live` check before they create or touch their run directory.

- the capture: opening it (backend/ingest/capture_reader.py `CaptureReader`) checks that it
  exists, that every file is a finished MCAP and that the frame topics are there;
- the models: every model file the chosen providers load is looked up in the registry
  (backend/models.py), which raises `ModelNotFound` naming the flag to set;
- the synthetic world: simulated providers read it from world.json beside the capture.

Endpoint providers cannot be checked offline beyond their configs (which check themselves);
their failures fall back per request and are counted in metrics.json.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from backend.models import ModelsConfig, clip_checkpoint, minilm_dir, sam_checkpoint, yolox_onnx
from shared.config import provider_kind
from shared.errors import ConfigError

_MODELS_OF: dict[tuple[str, str], Callable[[ModelsConfig], object]] = {
    ("segmenter", "yolox+depth"): yolox_onnx,
    ("segmenter", "sam"): sam_checkpoint,
    ("embedder", "appearance+label"): lambda models: minilm_dir(models.minilm),
    ("embedder", "clip"): clip_checkpoint,
    ("vlm", "embedded"): yolox_onnx,  # the embedded captioner runs YOLOX-Nano on the crops
}
"""(role, provider kind) -> the registry lookup of the model file that provider loads."""


def chosen_providers(config) -> dict[str, object]:
    """Role -> provider config of a MapConfig (segmenter, embedder) or BuildConfig (also vlm, llm, relations)."""
    roles = {"segmenter": config.perception.segmenter, "embedder": config.perception.embedder}
    providers = getattr(config, "providers", None)
    if providers is not None:
        roles.update(vlm=providers.vlm, llm=providers.llm, relations=config.relations)
    return roles


def check_models(config) -> None:
    """Raise ModelNotFound (one line naming the flag) unless every model file the run will load exists."""
    for role, provider in chosen_providers(config).items():
        lookup = _MODELS_OF.get((role, provider_kind(provider) or ""))
        if lookup is not None:
            lookup(config.models)
    if getattr(config, "providers", None) is not None:
        minilm_dir(config.models.minilm)  # the semantics stage compares captions with MiniLM whatever the providers


def check_simulated(config, world: Path | None, missing: str = "") -> None:
    """Simulated providers need the synthetic world (`world`: its world.json, None when there is none;
    `missing`: what the error says is wrong then)."""
    simulated = [role for role, provider in chosen_providers(config).items() if provider_kind(provider) == "simulated"]
    if simulated and world is None:
        missing = missing or f"{config.capture} has no world.json beside it"
        raise ConfigError(f"the simulated {', '.join(simulated)} run only on captures of the synthetic world, and "
                          f"{missing}; choose real or embedded providers")


def world_beside(capture: Path) -> Path | None:
    """The world.json beside a capture directory or .mcap file, None when there is none."""
    from backend.simulated.truth import WORLD_FILE

    capture = Path(capture)
    path = capture / WORLD_FILE if capture.is_dir() else capture.parent / WORLD_FILE
    return path if path.is_file() else None


def check_run_inputs(config) -> None:
    """The models and the synthetic world of a run on the capture at config.capture (the capture
    itself is checked by opening its reader)."""
    check_simulated(config, world_beside(config.capture))
    check_models(config)
