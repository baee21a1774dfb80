"""The ONNX segmenter on tiny models built here: class mapping, softmax confidence, resizing,
clear errors, and building through the plugin registry."""

from __future__ import annotations

import numpy as np
import pytest
from segmenter_checks import check_segmentation

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from octosplat.config.pipeline import load_config  # noqa: E402
from octosplat.core.errors import ValidationError  # noqa: E402
from octosplat.core.interfaces import BuildContext  # noqa: E402
from octosplat.core.types import CameraIntrinsics, Frame, SemanticClass  # noqa: E402
from octosplat.plugins import get_registry  # noqa: E402
from octosplat_segmenters.onnx_model import OnnxSegmenter, resolve_providers  # noqa: E402

# 1x1 conv, 3 colour channels -> 4 classes: red -> class 2, green -> class 0, else class 3.
WEIGHT = np.array([[-3.0, 5.0, 0.0], [0.0, 0.0, 0.0], [5.0, -3.0, 0.0], [0.0, 0.0, 0.0]], np.float32)
BIAS = np.array([0.0, -5.0, 0.0, 1.0], np.float32)
CLASS_MAP = {2: "fruit", 0: "leaf"}
PLAIN = {"mean": (0.0, 0.0, 0.0), "std": (1.0, 1.0, 1.0)}  # the model reads rgb / 255


def make_model(path, softmax: bool = False, size: tuple[int, int] | None = None):
    """Write the 1x1-conv model to ``path``; ``size``: a fixed input [h, w] (None: any)."""
    h, w = size if size else ("h", "w")
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, h, w])
    y = helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, 4, h, w])
    nodes = [helper.make_node("Conv", ["image", "W", "B"], ["logits" if softmax else "scores"])]
    if softmax:
        nodes.append(helper.make_node("Softmax", ["logits"], ["scores"], axis=1))
    inits = [
        numpy_helper.from_array(WEIGHT.reshape(4, 3, 1, 1), "W"),
        numpy_helper.from_array(BIAS, "B"),
    ]
    graph = helper.make_graph(nodes, "tiny_seg", [x], [y], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def make_frame(rgb: np.ndarray) -> Frame:
    H, W = rgb.shape[:2]
    return Frame(
        rgb=rgb,
        depth=np.ones((H, W), np.float32),
        intrinsics=CameraIntrinsics(W, H, 50.0, 50.0, W / 2, H / 2),
        T_world_cam=np.eye(4),
    )


def stripes(H: int = 12, W: int = 24) -> np.ndarray:
    """Red, green, blue, grey and black vertical stripes (uint8 [H, W, 3])."""
    colours = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (102, 102, 102), (0, 0, 0)]
    rgb = np.zeros((H, W, 3), np.uint8)
    for k, c in enumerate(colours):
        rgb[:, k * W // 5 : (k + 1) * W // 5] = c
    rgb[:, 5 * (W // 5) :] = colours[-1]
    return rgb


def expected_probabilities(rgb: np.ndarray) -> np.ndarray:
    """[H, W, 4] softmax of the conv's logits, computed by hand."""
    logits = rgb.astype(np.float64) / 255.0 @ WEIGHT.T.astype(np.float64) + BIAS
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def segmenter(path, **kw) -> OnnxSegmenter:
    return OnnxSegmenter(OnnxSegmenter.Config(model_path=str(path), class_map=CLASS_MAP, **PLAIN, **kw))


@pytest.mark.parametrize("softmax", [False, True], ids=["logits", "softmax"])
def test_labels_follow_the_class_map_and_confidence_is_the_softmax(tmp_path, softmax) -> None:
    seg = segmenter(make_model(tmp_path / "m.onnx", softmax=softmax), threads=1)
    assert seg.probabilities is softmax  # detected from the graph's Softmax node
    rgb = stripes()
    frame = make_frame(rgb)
    s = seg.segment(frame)
    check_segmentation(s, frame)
    p = expected_probabilities(rgb)
    want = np.array([SemanticClass.LEAF, 0, SemanticClass.FRUIT, 0])[p.argmax(axis=-1)]
    assert np.array_equal(s.labels, want)
    red, green = np.all(rgb == (255, 0, 0), -1), np.all(rgb == (0, 255, 0), -1)
    assert np.all(s.labels[red] == SemanticClass.FRUIT) and np.all(s.labels[green] == SemanticClass.LEAF)
    assert np.all(s.labels[~red & ~green] == SemanticClass.BACKGROUND)
    np.testing.assert_allclose(s.confidence, p.max(axis=-1), rtol=1e-5, atol=1e-6)


def test_declared_scores_override_detection(tmp_path) -> None:
    path = make_model(tmp_path / "m.onnx", softmax=True)
    rgb = stripes()
    auto = segmenter(path).segment(make_frame(rgb))
    forced = segmenter(path, scores="logits").segment(make_frame(rgb))  # a softmax of probabilities
    assert np.array_equal(auto.labels, forced.labels)
    assert np.all(forced.confidence < auto.confidence - 0.05)


def test_normalisation_defaults_to_imagenet(tmp_path) -> None:
    path = make_model(tmp_path / "m.onnx")
    seg = OnnxSegmenter(OnnxSegmenter.Config(model_path=str(path), class_map=CLASS_MAP))
    rgb = stripes()
    x = (rgb / 255.0 - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225])
    logits = x @ WEIGHT.T.astype(np.float64) + BIAS
    p = np.exp(logits - logits.max(-1, keepdims=True))
    p /= p.sum(-1, keepdims=True)
    np.testing.assert_allclose(seg.segment(make_frame(rgb)).confidence, p.max(-1), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("model_size,config_size", [((8, 16), None), (None, (5, 9))])
def test_frames_are_resized_to_the_model_and_back(tmp_path, model_size, config_size) -> None:
    seg = segmenter(make_model(tmp_path / "m.onnx", size=model_size), input_size=config_size)
    assert seg.input_size == (model_size or config_size)
    H, W = 30, 50
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:, : W // 2] = (255, 0, 0)
    rgb[:, W // 2 :] = (0, 255, 0)
    frame = make_frame(rgb)
    s = seg.segment(frame)
    check_segmentation(s, frame)
    margin = W // 5  # the model sees a blurred boundary
    assert np.all(s.labels[:, : W // 2 - margin] == SemanticClass.FRUIT)
    assert np.all(s.labels[:, W // 2 + margin :] == SemanticClass.LEAF)
    p_red = expected_probabilities(np.array([[255, 0, 0]], np.uint8)).max()
    np.testing.assert_allclose(s.confidence[:, :3], p_red, rtol=1e-4)


def test_a_fixed_model_size_must_match_the_configured_one(tmp_path) -> None:
    path = make_model(tmp_path / "m.onnx", size=(8, 16))
    with pytest.raises(ValidationError, match="input_size"):
        segmenter(path, input_size=(16, 16))


def test_bad_paths_names_and_providers_are_clear_errors(tmp_path) -> None:
    with pytest.raises(ValidationError, match="model_path.*missing.onnx"):
        segmenter(tmp_path / "missing.onnx")
    with pytest.raises(ValidationError, match="model_path"):
        segmenter(tmp_path)  # a folder
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ValidationError, match="model_path"):
        segmenter(junk)
    path = make_model(tmp_path / "m.onnx")
    with pytest.raises(ValidationError, match=r"input_name.*rgb.*\['image'\]"):
        segmenter(path, input_name="rgb")
    with pytest.raises(ValidationError, match=r"output_name.*logits.*\['scores'\]"):
        segmenter(path, output_name="logits")
    with pytest.raises(ValidationError, match="providers"):
        segmenter(path, providers=["NoSuchExecutionProvider"])


def test_a_class_the_model_lacks_is_a_clear_error(tmp_path) -> None:
    seg = OnnxSegmenter(
        OnnxSegmenter.Config(model_path=str(make_model(tmp_path / "m.onnx")), class_map={7: "fruit"})
    )
    with pytest.raises(ValidationError, match=r"class_map.*7.*4 output classes"):
        seg.segment(make_frame(stripes()))


def test_provider_resolution() -> None:
    cpu = ["CPUExecutionProvider"]
    assert resolve_providers("auto", cpu) == cpu
    jetson = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
    assert resolve_providers("auto", jetson[::-1]) == jetson
    assert resolve_providers(["CUDAExecutionProvider"], jetson) == ["CUDAExecutionProvider"]
    with pytest.raises(ValidationError, match="providers"):
        resolve_providers(["CUDAExecutionProvider"], cpu)


def test_builds_through_the_registry_from_a_yaml_config(tmp_path) -> None:
    path = make_model(tmp_path / "m.onnx")
    yaml_path = tmp_path / "run.yaml"
    yaml_path.write_text(
        "segmenter:\n  type: onnx\n"
        f"  model_path: {path}\n"
        "  class_map: {2: fruit, 0: leaf}\n"
        "  mean: [0, 0, 0]\n  std: [1, 1, 1]\n",
        encoding="utf-8",
    )
    config = load_config(yaml_path)
    seg = get_registry().build("segmenter", config.segmenter, BuildContext())
    assert isinstance(seg, OnnxSegmenter) and seg.providers[-1] == "CPUExecutionProvider"
    s = seg.segment(make_frame(stripes()))
    assert s.labels[0, 0] == SemanticClass.FRUIT and s.labels[0, 6] == SemanticClass.LEAF
    assert s.labels[0, 10] == SemanticClass.BACKGROUND
