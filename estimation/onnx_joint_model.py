"""A joint model exported to ONNX in the predecessor robot's convention, run in numpy.

That robot's contract (its ``export_onnx.py``): input ``input``, float32 (batch, 3), the de-biased coil field
at any scale (the graph normalizes it); output ``output``, float32 (batch, 3), the joint's unit direction
d = (sin l cos t, sin l sin t, cos l), colatitude l = 0 when straight, i.e. the child's axis in the
parent's sensor frame, +z straight. (Its ``--raw`` variant takes unit inputs and gives unnormalized
outputs; both are handled: the field is normalized here before the graph, the output after it.)

:class:`OnnxJointModel` stands where :class:`estimation.joint_model.JointModel` does: ``child_direction``
(what the observers and the calibration call) gives M_e f(dB) in our board frame, ``predict`` our f (the
parent axis e = -z in the child frame, unit). Our board frame is ``board_from_sensor`` times that robot's
sensor frame (default a half turn about x: its straight +z is our hanging -z; the same default as the
modtenv1 reader, :data:`tdcr.plants.hardware.modtenv1.BOARD_FROM_SENSOR`), so

    child_direction(dB) = R d(R^T dB),   predict(dB) = M_e child_direction(dB).

The input's scale does not matter (f is amplitude-free, as ours): fields in T are normalized in float64
before they reach the float32 graph.

The graph and its weights are read with the ``onnx`` package and evaluated by a small numpy interpreter
over the operators a torch-exported MLP produces (SUPPORTED_OPS); any other operator is refused at load
with its name.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tdcr.estimation.joint_model import M_E
from tdcr.plants.hardware.modtenv1 import BOARD_FROM_SENSOR  # that robot's sensor frame -> our board frame
INPUT_NAME, OUTPUT_NAME = "input", "output"


def _attrs(node) -> dict:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _erf(x: np.ndarray) -> np.ndarray:
    from scipy.special import erf

    return erf(x).astype(x.dtype, copy=False)


def _gemm(x, a):
    A, B = x[0], x[1]
    if a.get("transA", 0):
        A = A.T
    if a.get("transB", 0):
        B = B.T
    y = a.get("alpha", 1.0) * (A @ B)
    if len(x) > 2 and x[2] is not None:
        y = y + a.get("beta", 1.0) * x[2]
    return y


def _reduce(fn):
    def op(x, a):
        axes = a.get("axes")
        if axes is None and len(x) > 1 and x[1] is not None:
            axes = x[1].tolist()
        keep = bool(a.get("keepdims", 1))
        if axes is None or len(axes) == 0:
            if a.get("noop_with_empty_axes", 0):
                return x[0]
            axes = None
        return fn(x[0], None if axes is None else tuple(int(k) for k in axes), keep)
    return op


def _clip(x, a):
    lo = a.get("min", x[1] if len(x) > 1 and x[1] is not None and x[1].size else -np.inf)
    hi = a.get("max", x[2] if len(x) > 2 and x[2] is not None and x[2].size else np.inf)
    return np.clip(x[0], lo, hi)


def _flatten(x, a):
    k = a.get("axis", 1)
    s = x[0].shape
    k = k % len(s) if len(s) else 0
    return x[0].reshape(int(np.prod(s[:k], dtype=int)), -1)


def _reshape(x, a):
    shape = [int(v) for v in x[1]]
    shape = [x[0].shape[k] if v == 0 and not a.get("allowzero", 0) else v for k, v in enumerate(shape)]
    return x[0].reshape(shape)


def _gelu(x, a):
    v = x[0]
    if a.get("approximate", b"none") in (b"tanh", "tanh"):
        return 0.5 * v * (1 + np.tanh(math.sqrt(2 / math.pi) * (v + 0.044715 * v**3)))
    return 0.5 * v * (1 + _erf(v / np.sqrt(np.asarray(2.0, v.dtype))))


def _squeeze(x, a):
    axes = a.get("axes", None if len(x) < 2 or x[1] is None else x[1].tolist())
    return np.squeeze(x[0], axis=None if axes is None else tuple(axes))


def _unsqueeze(x, a):
    axes = a.get("axes", None if len(x) < 2 or x[1] is None else x[1].tolist())
    y = x[0]
    for k in sorted(int(v) % (y.ndim + len(axes)) for v in axes):
        y = np.expand_dims(y, k)
    return y


_OPS = {
    "Gemm": _gemm,
    "MatMul": lambda x, a: x[0] @ x[1],
    "Add": lambda x, a: x[0] + x[1],
    "Sub": lambda x, a: x[0] - x[1],
    "Mul": lambda x, a: x[0] * x[1],
    "Div": lambda x, a: x[0] / x[1],
    "Pow": lambda x, a: np.power(x[0], x[1]),
    "Sqrt": lambda x, a: np.sqrt(x[0]),
    "Neg": lambda x, a: -x[0],
    "Abs": lambda x, a: np.abs(x[0]),
    "Exp": lambda x, a: np.exp(x[0]),
    "Erf": lambda x, a: _erf(x[0]),
    "Relu": lambda x, a: np.maximum(x[0], 0),
    "Tanh": lambda x, a: np.tanh(x[0]),
    "Sigmoid": lambda x, a: 1.0 / (1.0 + np.exp(-x[0])),
    "LeakyRelu": lambda x, a: np.where(x[0] >= 0, x[0], a.get("alpha", 0.01) * x[0]),
    "Elu": lambda x, a: np.where(x[0] > 0, x[0], a.get("alpha", 1.0) * np.expm1(x[0])),
    "Selu": lambda x, a: a.get("gamma", 1.0507009873554805) * np.where(
        x[0] > 0, x[0], a.get("alpha", 1.6732632423543772) * np.expm1(x[0])),
    "Gelu": _gelu,
    "ReduceL2": _reduce(lambda v, ax, keep: np.sqrt(np.sum(v * v, axis=ax, keepdims=keep))),
    "ReduceSum": _reduce(lambda v, ax, keep: np.sum(v, axis=ax, keepdims=keep)),
    "ReduceSumSquare": _reduce(lambda v, ax, keep: np.sum(v * v, axis=ax, keepdims=keep)),
    "ReduceMean": _reduce(lambda v, ax, keep: np.mean(v, axis=ax, keepdims=keep)),
    "Clip": _clip,
    "Max": lambda x, a: np.maximum.reduce(x),
    "Min": lambda x, a: np.minimum.reduce(x),
    "Constant": None,                      # handled in _constant
    "Identity": lambda x, a: x[0],
    "Dropout": lambda x, a: x[0],          # inference: the identity
    "Flatten": _flatten,
    "Reshape": _reshape,
    "Shape": lambda x, a: np.array(x[0].shape[a.get("start", 0):a.get("end", None)], dtype=np.int64),
    "Gather": lambda x, a: np.take(x[0], x[1].astype(np.int64), axis=a.get("axis", 0)),
    "Squeeze": _squeeze,
    "Unsqueeze": _unsqueeze,
    "Concat": lambda x, a: np.concatenate(x, axis=a["axis"]),
    "Expand": lambda x, a: x[0] * np.ones([int(v) for v in x[1]], dtype=x[0].dtype),
    "Cast": None,                          # handled in _cast
    "ConstantOfShape": None,               # handled in _constant_of_shape
}
SUPPORTED_OPS = tuple(sorted(_OPS))


def _constant(node) -> np.ndarray:
    from onnx import numpy_helper

    a = {x.name: x for x in node.attribute}
    if "value" in a:
        return numpy_helper.to_array(a["value"].t)
    if "value_float" in a:
        return np.array(a["value_float"].f, dtype=np.float32)
    if "value_floats" in a:
        return np.array(list(a["value_floats"].floats), dtype=np.float32)
    if "value_int" in a:
        return np.array(a["value_int"].i, dtype=np.int64)
    if "value_ints" in a:
        return np.array(list(a["value_ints"].ints), dtype=np.int64)
    raise ValueError(f"onnx joint model: expected a Constant with a tensor, float(s) or int(s), got attributes "
                     f"{sorted(a)} in node {node.name!r}")


def _constant_of_shape(node, shape: np.ndarray) -> np.ndarray:
    from onnx import numpy_helper

    value = next((numpy_helper.to_array(a.t) for a in node.attribute if a.name == "value"), np.zeros(1, np.float32))
    return np.full([int(v) for v in shape], value.reshape(-1)[0], dtype=value.dtype)


def _cast(x: np.ndarray, to: int) -> np.ndarray:
    from onnx import helper

    return x.astype(helper.tensor_dtype_to_np_dtype(to))


class OnnxJointModel:
    """A predecessor-convention ONNX joint model f, usable wherever our JointModel is (see the module docstring).

    Parameters
    ----------
    path : the .onnx file
    board_from_sensor : (3, 3) rotation, our board frame from that robot's sensor frame
    """

    def __init__(self, path: str | Path, *, board_from_sensor: np.ndarray = BOARD_FROM_SENSOR) -> None:
        import onnx
        from onnx import numpy_helper

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"onnx joint model: expected an .onnx file, got {self.path} (no such file)")
        try:
            model = onnx.load(str(self.path))
        except Exception as err:  # a file that is not a protobuf of a model
            raise ValueError(f"onnx joint model: expected an ONNX model in {self.path}, got {type(err).__name__}: "
                             f"{err}") from None
        g = model.graph
        R = np.asarray(board_from_sensor, dtype=float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise ValueError(f"onnx joint model: expected board_from_sensor a (3, 3) rotation, got {R.tolist()}")
        self.R = R
        unsupported = sorted({n.op_type for n in g.node if n.op_type not in _OPS or n.domain not in ("", "ai.onnx")})
        if unsupported:
            raise ValueError(f"onnx joint model: expected operators among {', '.join(SUPPORTED_OPS)}, got "
                             f"{', '.join(unsupported)} in {self.path}")
        self._inits = {t.name: numpy_helper.to_array(t) for t in g.initializer}
        inputs = [i for i in g.input if i.name not in self._inits]
        if [i.name for i in inputs] != [INPUT_NAME]:
            raise ValueError(f"onnx joint model: expected one input named {INPUT_NAME!r}, got "
                             f"{[i.name for i in inputs]} in {self.path}")
        if [o.name for o in g.output] != [OUTPUT_NAME]:
            raise ValueError(f"onnx joint model: expected one output named {OUTPUT_NAME!r}, got "
                             f"{[o.name for o in g.output]} in {self.path}")
        for what, vi in (("input", inputs[0]), ("output", g.output[0])):
            t = vi.type.tensor_type
            dims = [d.dim_value if d.HasField("dim_value") else None for d in t.shape.dim]
            if t.elem_type != onnx.TensorProto.FLOAT or len(dims) != 2 or dims[1] != 3:
                shape = "(" + ", ".join("batch" if d is None else str(d) for d in dims) + ")"
                raise ValueError(f"onnx joint model: expected {what} {vi.name!r} float32 of shape (batch, 3), got "
                                 f"{onnx.helper.tensor_dtype_to_np_dtype(t.elem_type) if t.elem_type else '?'} of "
                                 f"shape {shape} in {self.path}")
        self._nodes = list(g.node)
        known = set(self._inits) | {INPUT_NAME, ""}
        for node in self._nodes:  # in order, as the interpreter runs them: every input made before it is read
            missing = [name for name in node.input if name not in known]
            if missing:
                raise ValueError(f"onnx joint model: expected every node's inputs made by an earlier node, an "
                                 f"initializer or the input, got {node.op_type} node {node.name!r} reading "
                                 f"{', '.join(map(repr, missing))} in {self.path}")
            known.update(node.output)
        if OUTPUT_NAME not in known:
            raise ValueError(f"onnx joint model: expected a node that makes {OUTPUT_NAME!r}, got none in {self.path}")
        self.opset = max((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), default=None)
        self.metadata = {"source": "onnx", "path": str(self.path), "opset": self.opset,
                         "convention": "modtenv1: output d = child axis in the parent sensor frame, +z straight",
                         **{p.key: p.value for p in model.metadata_props}}
        self._probe()

    def _probe(self) -> None:
        """Run the graph once on fields around a straight joint: it must give finite, non-zero directions (NaN
        weights, a graph of zeros, a wrong shape are refused at load, not mid-run)."""
        probe = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0], [0.0, -0.3, 1.0], [0.2, 0.2, 0.9]], dtype=np.float32)
        try:
            out = np.asarray(self.run(probe), dtype=float)
        except Exception as err:
            raise ValueError(f"onnx joint model: expected the graph in {self.path} to run, got {type(err).__name__}: "
                             f"{err}") from None
        norms = np.linalg.norm(out, axis=-1) if out.shape == probe.shape else None
        if norms is None or not np.all(np.isfinite(out)) or np.any(norms < 1e-6):
            raise ValueError(f"onnx joint model: expected finite, non-zero directions of shape (batch, 3) from "
                             f"{self.path}, got {'shape ' + str(out.shape) if norms is None else out.round(4).tolist()} "
                             "for fields near a straight joint")

    # --- the graph -------------------------------------------------------------------------
    def run(self, x: np.ndarray) -> np.ndarray:
        """The graph's own output for input ``x`` (batch, 3) float32 (no frame change, no normalization)."""
        x = np.asarray(x)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"onnx joint model: expected an input of shape (batch, 3), got {x.shape}")
        env: dict[str, np.ndarray | None] = {**self._inits, INPUT_NAME: x.astype(np.float32), "": None}
        for node in self._nodes:
            if node.op_type == "Constant":
                env[node.output[0]] = _constant(node)
                continue
            args = [env[name] for name in node.input]
            a = _attrs(node)
            if node.op_type == "Cast":
                y = _cast(args[0], a["to"])
            elif node.op_type == "ConstantOfShape":
                y = _constant_of_shape(node, args[0])
            else:
                y = _OPS[node.op_type](args, a)
            env[node.output[0]] = np.asarray(y)
        return env[OUTPUT_NAME]

    # --- the JointModel interface ------------------------------------------------------------
    def child_direction(self, dB_S: np.ndarray) -> np.ndarray:
        """M_e f(dB): the child's unit direction in the parent board frame, (k, 3) or (3,) like ``dB_S``."""
        dB = np.asarray(dB_S, dtype=float)
        if dB.shape[-1:] != (3,) or dB.ndim > 2:
            raise ValueError(f"onnx joint model: expected fields of shape (k, 3) or (3,), got {dB.shape}")
        x = np.atleast_2d(dB) @ self.R          # R^T dB per row: into that robot's sensor frame
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
        d = self.run(x.astype(np.float32)).astype(float)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        u = d @ self.R.T
        return u[0] if dB.ndim == 1 else u

    def predict(self, dB_S: np.ndarray) -> np.ndarray:
        """f(dB): the parent axis e in the child frame, unit, (k, 3) or (3,) like ``dB_S`` (JointModel.predict)."""
        return self.child_direction(dB_S) @ M_E.T

    def check_robot(self, config) -> None:
        """Accepted for any robot: the file records no rig geometry (as our models trained on robot data)."""
        return None

    @classmethod
    def load(cls, path: str | Path, **options) -> "OnnxJointModel":
        return cls(path, **options)
