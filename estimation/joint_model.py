"""The learned joint direction model f (paper, Joint Model and Training): loading and the numpy forward pass.

f maps a coil field dB (receiver frame) to a unit vector: the parent's hanging
axis e = -z expressed in the child board's frame, which eq:directions turns
into the child's direction in the parent frame with M_e = 2 e e^T - I. Input
normalization is part of f: dB is first scaled to unit length (removing the
field's amplitude), then standardized with the training set's mean and
spread. Hidden layers use tanh.

An artifact is one ``.npz`` file: arrays ``W0, b0, W1, b1, ...``,
``input_mean``, ``input_std`` and a JSON ``metadata`` string (format version,
training figures, conventions). It loads without torch or the training code.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tdcr.plants.files import is_npz_artifact, read_npz_artifact, require_file, write_atomically

FORMAT_VERSION = 1
#: the artifact's "kind" in its metadata (a calibration file is refused as a joint model, and the reverse)
KIND = "joint_model"
E_AXIS = np.array([0.0, 0.0, -1.0])
#: M_e = 2 e e^T - I: the parent axis in the child frame -> the child's direction in the parent frame
M_E = 2.0 * np.outer(E_AXIS, E_AXIS) - np.eye(3)


def normalize_field(dB: np.ndarray) -> np.ndarray:
    """dB / |dB| along the last axis (the amplitude-free input of f)."""
    dB = np.asarray(dB, dtype=float)
    return dB / np.linalg.norm(dB, axis=-1, keepdims=True)


def joint_geometry(config) -> dict:
    """The RobotConfig fields that shape one joint's coil field at its receiver (recorded with a rig-trained
    model and checked against the robot it is used on)."""
    coil = config.coil
    return {"pivot_radius_m": config.pivot_radius_m, "electronics_offset_m": config.electronics_offset_m,
            "pivot_to_next_m": config.pivot_to_next_m, "mag_chip_offset_m": list(config.mag_chip_offset_m),
            "coil.outer_radius_m": coil.outer_radius_m, "coil.alpha": list(coil.alpha),
            "coil.beta_rad": list(coil.beta_rad), "coil.turns_per_layer": coil.turns_per_layer,
            "coil.pitch_m": coil.pitch_m, "coil.board_thickness_m": coil.board_thickness_m}


@dataclass(frozen=True, eq=False)
class JointModel:
    """An MLP f: dB (k, 3) -> unit parent axis in the child frame (k, 3)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    input_mean: np.ndarray
    input_std: np.ndarray
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ValueError(f"joint model: expected matching weight and bias layers, got {len(self.weights)} and {len(self.biases)}")
        if self.weights[0].shape[1] != 3 or self.weights[-1].shape[0] != 3:
            raise ValueError(f"joint model: expected 3 inputs and 3 outputs, got {self.weights[0].shape[1]} and {self.weights[-1].shape[0]}")

    def predict(self, dB_S: np.ndarray) -> np.ndarray:
        """f(dB): (k, 3) or (3,) fields -> unit vectors of the same shape."""
        x = np.atleast_2d(normalize_field(dB_S))
        h = (x - self.input_mean) / self.input_std
        for W, b in zip(self.weights[:-1], self.biases[:-1]):
            h = np.tanh(h @ W.T + b)
        out = h @ self.weights[-1].T + self.biases[-1]
        out = out / np.linalg.norm(out, axis=1, keepdims=True)
        return out[0] if np.ndim(dB_S) == 1 else out

    def child_direction(self, dB_S: np.ndarray) -> np.ndarray:
        """M_e f(dB): the child's direction in the parent frame (eq:directions, before A_i W_i and R_{i-1})."""
        return self.predict(dB_S) @ M_E.T

    def check_robot(self, config) -> None:
        """Refuse a model trained on a rig whose joint geometry differs from this robot's.

        f describes one joint (a coil, its pivot and the next board's magnetometer), so a model holds for
        a robot of any module count; what it cannot survive is another geometry. Models that do not
        record their rig's geometry (real rig data) are accepted.
        """
        trained = self.metadata.get("rig_geometry")
        if trained is None:
            return
        robot = joint_geometry(config)
        differ = sorted(k for k in set(trained) | set(robot) if not np.allclose(trained.get(k, np.nan), robot.get(k, np.nan)))
        if differ:
            pairs = "; ".join(f"{k}: trained {trained.get(k)!r}, robot {robot.get(k)!r}" for k in differ)
            raise ValueError(f"joint model: expected one trained on this robot's joint geometry, got another ({pairs})")

    def save(self, path: str | Path) -> Path:
        """Write the artifact at exactly ``path`` (atomically: a reader never sees a torn file)."""
        arrays = {f"W{i}": W for i, W in enumerate(self.weights)} | {f"b{i}": b for i, b in enumerate(self.biases)}
        meta = {**self.metadata, "format_version": FORMAT_VERSION, "kind": KIND}
        return write_atomically(path, lambda f: np.savez(f, input_mean=self.input_mean, input_std=self.input_std,
                                                         metadata=np.array(json.dumps(meta)), **arrays),
                                replaces=is_npz_artifact(KIND))

    @classmethod
    def load(cls, path: str | Path) -> "JointModel":
        """Read an artifact written by :meth:`save` (format and kind checked)."""
        path = require_file(path, "joint model", "an .npz artifact written by tdcr train-joint-model")
        meta, z = read_npz_artifact(path, "joint model", KIND, FORMAT_VERSION, ("input_mean", "input_std", "W0", "b0"))
        n = len([k for k in z if k.startswith("W")])
        missing = [f"{p}{i}" for i in range(n) for p in "Wb" if f"{p}{i}" not in z]
        if missing:
            raise ValueError(f"joint model: expected weight and bias arrays W0..W{n - 1}, b0..b{n - 1} in {path}, "
                             f"missing {', '.join(missing)}")
        return cls(tuple(z[f"W{i}"] for i in range(n)), tuple(z[f"b{i}"] for i in range(n)),
                   z["input_mean"], z["input_std"], meta)


def load_joint_model(path: str | Path):
    """A joint model from its file: our artifact (.npz, :meth:`JointModel.load`) or an ONNX export in the
    predecessor robot's convention (.onnx, :class:`~tdcr.estimation.onnx_joint_model.OnnxJointModel`)."""
    if Path(path).suffix.lower() == ".onnx":
        from tdcr.estimation.onnx_joint_model import OnnxJointModel

        return OnnxJointModel(path)
    return JointModel.load(path)
