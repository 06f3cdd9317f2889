"""The ONNX joint model (the predecessor robot's convention) run in numpy, against torch on a model of our own."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from onnx import TensorProto, helper  # noqa: E402

from tdcr.estimation.joint_model import M_E  # noqa: E402
from tdcr.estimation.onnx_joint_model import BOARD_FROM_SENSOR, OnnxJointModel  # noqa: E402

SCALES = (1e-6, 1e-4, 1.0, 37.0, 1e3)     # T, tens of uT, unit, uT-scale, raw counts


class UnitInUnitOut(torch.nn.Module):
    """That robot's export: the field normalized in the graph, the MLP, the output normalized."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, x):
        x = x / x.norm(dim=1, keepdim=True).clamp_min(1e-12)
        y = self.net(x)
        return y / y.norm(dim=1, keepdim=True).clamp_min(1e-12)


def mlp(activation: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(3, 32), activation, torch.nn.Linear(32, 24), activation,
                               torch.nn.Linear(24, 3))


def export(module: torch.nn.Module, path, *, input_name: str = "input", opset: int = 17) -> None:
    module.eval()
    torch.onnx.export(module, (torch.tensor([[12.0, -3.5, 40.0]]),), str(path), dynamo=False,
                      input_names=[input_name], output_names=["output"],
                      dynamic_axes={input_name: {0: "batch"}, "output": {0: "batch"}}, opset_version=opset)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("activation", [torch.nn.Tanh(), torch.nn.ReLU(), torch.nn.GELU(), torch.nn.Sigmoid(),
                                        torch.nn.LeakyReLU(0.1), torch.nn.ELU(), torch.nn.SELU()],
                         ids=lambda a: type(a).__name__)
def test_numpy_equals_torch_at_every_input_scale(tmp_path, activation):
    wrapped = UnitInUnitOut(mlp(activation))
    export(wrapped, tmp_path / "f.onnx")
    model = OnnxJointModel(tmp_path / "f.onnx")
    rng = np.random.default_rng(7)
    directions = rng.normal(size=(64, 3))
    for scale in SCALES:
        x = (directions * scale).astype(np.float32)
        with torch.no_grad():
            ref = wrapped(torch.from_numpy(x)).numpy()
        np.testing.assert_allclose(model.run(x), ref, atol=1e-5, rtol=0)
        # what the observers call: the same direction turned into our board frame, at any scale
        R = BOARD_FROM_SENSOR
        dB_board = (directions * scale) @ R.T
        with torch.no_grad():
            d = wrapped(torch.from_numpy((directions / np.linalg.norm(directions, axis=1, keepdims=True))
                                         .astype(np.float32))).numpy().astype(float)
        np.testing.assert_allclose(model.child_direction(dB_board), d @ R.T, atol=1e-5)
        np.testing.assert_allclose(model.predict(dB_board), d @ R.T @ M_E.T, atol=1e-5)
        np.testing.assert_allclose(model.child_direction(dB_board[0]), (d @ R.T)[0], atol=1e-5)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_raw_export_and_a_straight_joint(tmp_path):
    """The bare MLP (its --raw export: unit input, logits out) gives the same directions; a model whose output is
    +z (that robot's straight joint) is our straight joint: e = -z in the parent frame, f = e."""
    net = mlp(torch.nn.Tanh(), seed=3)
    export(net, tmp_path / "raw.onnx")
    export(UnitInUnitOut(net), tmp_path / "baked.onnx")
    raw, baked = OnnxJointModel(tmp_path / "raw.onnx"), OnnxJointModel(tmp_path / "baked.onnx")
    dB = np.random.default_rng(2).normal(size=(20, 3)) * 80e-6
    np.testing.assert_allclose(raw.child_direction(dB), baked.child_direction(dB), atol=1e-5)

    class Straight(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("z", torch.tensor([0.0, 0.0, 1.0]))

        def forward(self, x):
            return x * 0.0 + self.z

    export(Straight(), tmp_path / "straight.onnx")
    s = OnnxJointModel(tmp_path / "straight.onnx")
    np.testing.assert_allclose(s.child_direction(dB), np.tile([0.0, 0.0, -1.0], (20, 1)), atol=1e-7)
    np.testing.assert_allclose(s.predict(dB), np.tile([0.0, 0.0, -1.0], (20, 1)), atol=1e-7)


def graph_file(path, nodes, *, inputs=None, outputs=None, initializers=()):
    inputs = inputs or [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["batch", 3])]
    outputs = outputs or [helper.make_tensor_value_info("output", TensorProto.FLOAT, ["batch", 3])]
    g = helper.make_graph(nodes, "g", inputs, outputs, initializer=list(initializers))
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    return path


def test_an_unsupported_operator_is_refused_by_name(tmp_path):
    p = graph_file(tmp_path / "lstm.onnx", [helper.make_node("Softplus", ["input"], ["h"]),
                                            helper.make_node("Relu", ["h"], ["output"])])
    with pytest.raises(ValueError, match="got Softplus in"):
        OnnxJointModel(p)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_wrong_input_name_or_shape_is_refused(tmp_path):
    export(UnitInUnitOut(mlp(torch.nn.Tanh())), tmp_path / "named.onnx", input_name="x")
    with pytest.raises(ValueError, match=r"expected one input named 'input', got \['x'\]"):
        OnnxJointModel(tmp_path / "named.onnx")
    four = graph_file(tmp_path / "four.onnx", [helper.make_node("Identity", ["input"], ["output"])],
                      inputs=[helper.make_tensor_value_info("input", TensorProto.FLOAT, ["batch", 4])])
    with pytest.raises(ValueError, match=r"expected input 'input' float32 of shape \(batch, 3\), got .* \(batch, 4\)"):
        OnnxJointModel(four)
    doubles = graph_file(tmp_path / "f64.onnx", [helper.make_node("Identity", ["input"], ["output"])],
                         inputs=[helper.make_tensor_value_info("input", TensorProto.DOUBLE, ["batch", 3])])
    with pytest.raises(ValueError, match="float32 of shape"):
        OnnxJointModel(doubles)
    ok = OnnxJointModel(graph_file(tmp_path / "id.onnx", [helper.make_node("Identity", ["input"], ["output"])]))
    with pytest.raises(ValueError, match=r"expected an input of shape \(batch, 3\), got \(5, 2\)"):
        ok.run(np.zeros((5, 2), np.float32))
    with pytest.raises(FileNotFoundError, match="expected an .onnx file"):
        OnnxJointModel(tmp_path / "missing.onnx")


def test_a_graph_that_cannot_run_or_gives_no_direction_is_refused_at_load(tmp_path):
    from onnx import numpy_helper

    dangling = graph_file(tmp_path / "dangling.onnx", [helper.make_node("Add", ["input", "bias"], ["output"])])
    with pytest.raises(ValueError, match="reading 'bias'"):
        OnnxJointModel(dangling)
    loop = graph_file(tmp_path / "loop.onnx", [helper.make_node("Add", ["input", "output"], ["output"])])
    with pytest.raises(ValueError, match="reading 'output'"):
        OnnxJointModel(loop)
    for name, w in (("nan", np.full((3, 3), np.nan, dtype=np.float32)), ("zero", np.zeros((3, 3), dtype=np.float32))):
        p = graph_file(tmp_path / f"{name}.onnx", [helper.make_node("MatMul", ["input", "W"], ["output"])],
                       initializers=[numpy_helper.from_array(w, "W")])
        with pytest.raises(ValueError, match="expected finite, non-zero directions"):
            OnnxJointModel(p)
