"""The SAM and CLIP adapters against test doubles of segment_anything and open_clip."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from backend.ingest.posed_frame import PosedFrame
from backend.models import ModelNotFound, ModelsConfig
from backend.perception.base import Detection
from backend.perception.clip import ClipConfig, ClipEmbedder, padded_crop_box
from backend.perception.factory import PerceptionConfig, make_embedder, make_segmenter
from backend.providers import BuildContext
from backend.perception.sam import SamConfig, SamSegmenter, sam_output_to_detection
from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from tests.doubles import fake_open_clip, fake_segment_anything


@pytest.fixture
def fake_sam(monkeypatch):
    monkeypatch.setitem(sys.modules, "segment_anything", fake_segment_anything)
    fake_segment_anything.SamAutomaticMaskGenerator.instances.clear()
    return fake_segment_anything


@pytest.fixture
def fake_clip(monkeypatch):
    pytest.importorskip("torch")
    monkeypatch.setitem(sys.modules, "open_clip", fake_open_clip)
    fake_open_clip.calls.clear()
    return fake_open_clip


def _frame():
    rgb = np.zeros((60, 80, 3), np.uint8)
    rgb[10:30, 10:40] = (200, 20, 20)  # red block
    rgb[35:55, 50:75] = (20, 20, 200)  # blue block
    return PosedFrame(0, 0, rgb, np.ones((60, 80), np.float32), CameraIntrinsics(width=80, height=60), Pose.identity())


def test_sam_adapter_converts_records(fake_sam, tmp_path):
    ckpt = tmp_path / "sam_vit_b.pth"
    ckpt.write_bytes(b"weights")
    seg = SamSegmenter(SamConfig(model_type="vit_b", device="cpu", points_per_side=8, pred_iou_thresh=0.5),
                       ModelsConfig(sam_checkpoint=str(ckpt)))
    (gen,) = fake_sam.SamAutomaticMaskGenerator.instances
    assert gen.kwargs["points_per_side"] == 8 and gen.kwargs["pred_iou_thresh"] == 0.5
    assert gen.kwargs["output_mode"] == "binary_mask"
    assert gen.model.model_type == "vit_b" and gen.model.device == "cpu" and gen.model.checkpoint == str(ckpt)
    dets = seg.segment(_frame())
    assert len(dets) == 2 and all(d.label is None and d.source == "sam" for d in dets)
    boxes = sorted(d.box_xyxy for d in dets)
    assert boxes == [(10, 10, 40, 30), (50, 35, 75, 55)]  # exclusive, from SAM's inclusive XYWH
    assert dets[0].confidence >= dets[1].confidence and dets[0].confidence == pytest.approx(0.99)
    assert sorted(int(d.mask.sum()) for d in dets) == [500, 600]


def test_sam_record_shape_check():
    record = {"segmentation": np.zeros((4, 4), bool), "bbox": [0, 0, 1, 1], "predicted_iou": 0.9}
    with pytest.raises(ValueError, match="shape"):
        sam_output_to_detection(record, (5, 5))


def test_sam_config_and_checkpoint_errors(fake_sam, tmp_path):
    with pytest.raises(ValueError, match="model_type"):
        SamConfig(model_type="vit_xl")
    with pytest.raises(ModelNotFound, match="needs a checkpoint: set --models.sam-checkpoint PATH"):
        SamSegmenter(SamConfig())
    with pytest.raises(FileNotFoundError, match="--models.sam-checkpoint points to .* not a file"):
        SamSegmenter(SamConfig(), ModelsConfig(sam_checkpoint=str(tmp_path / "missing.pth")))


def test_missing_libraries_name_the_gpu_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "segment_anything", None)  # makes `import segment_anything` fail
    monkeypatch.setitem(sys.modules, "open_clip", None)
    ckpt = tmp_path / "sam.pth"
    ckpt.write_bytes(b"w")
    with pytest.raises(ImportError, match=r"pip install 'rag3dsg\[gpu\]'"):
        SamSegmenter(SamConfig(), ModelsConfig(sam_checkpoint=str(ckpt)))
    with pytest.raises(ImportError, match=r"pip install 'rag3dsg\[gpu\]'"):
        ClipEmbedder(ClipConfig(device="cpu"))


def test_padded_crop_box():
    assert padded_crop_box((10, 10, 40, 30), (60, 80), 0.1, 2) == (7, 7, 43, 33)
    assert padded_crop_box((0, 0, 10, 10), (60, 80), 0.0, 5) == (0, 0, 15, 15)


def test_clip_adapter_embeds_crops(fake_clip, tmp_path):
    emb = ClipEmbedder(ClipConfig(model_name="ViT-B-32", pretrained="openai", device="cpu", batch_size=2))
    assert fake_clip.calls[-1]["pretrained"] == "openai" and fake_clip.calls[-1]["device"] == "cpu"
    assert emb.dim == fake_clip.EMBED_DIM
    frame = _frame()
    dets = [
        Detection(mask=np.zeros((60, 80), bool), box_xyxy=(10, 10, 40, 30), confidence=1.0),
        Detection(mask=np.zeros((60, 80), bool), box_xyxy=(12, 12, 38, 28), confidence=1.0),
        Detection(mask=np.zeros((60, 80), bool), box_xyxy=(50, 35, 75, 55), confidence=1.0),
    ]
    emb.embed(frame, dets)
    assert emb._model.seen_batches == [(2, 3, 32, 32), (1, 3, 32, 32)]
    f = np.stack([d.embedding for d in dets])
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), 1.0, atol=1e-5)
    assert f[0] @ f[1] > f[0] @ f[2]  # two crops of the red block vs the blue one
    text = emb.encode_text(["a red block", "a blue block"])
    assert text.shape == (2, fake_clip.EMBED_DIM)
    np.testing.assert_allclose(np.linalg.norm(text, axis=1), 1.0, atol=1e-5)


def test_clip_checkpoint_path(fake_clip, tmp_path):
    with pytest.raises(FileNotFoundError, match="--models.clip-checkpoint points to .* not a file"):
        ClipEmbedder(ClipConfig(model_name="ViT-B-32", device="cpu"), ModelsConfig(clip_checkpoint=str(tmp_path / "none.pt")))
    ckpt = tmp_path / "clip.pt"
    ckpt.write_bytes(b"w")
    ClipEmbedder(ClipConfig(model_name="ViT-B-32", device="cpu"), ModelsConfig(clip_checkpoint=str(ckpt)))
    assert fake_clip.calls[-1]["pretrained"] == str(ckpt)


def test_factory_builds_gpu_providers(fake_sam, fake_clip, tmp_path):
    ckpt = tmp_path / "sam.pth"
    ckpt.write_bytes(b"w")
    cfg = PerceptionConfig(segmenter=SamConfig(device="cpu"), embedder=ClipConfig(model_name="ViT-B-32", device="cpu"))
    context = BuildContext(models=ModelsConfig(sam_checkpoint=str(ckpt)))
    assert isinstance(make_segmenter(cfg, context), SamSegmenter)
    assert isinstance(make_embedder(cfg, context), ClipEmbedder)
