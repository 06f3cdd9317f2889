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

from tdcr.plants.files import require_file

FORMAT_VERSION = 1
E_AXIS = np.array([0.0, 0.0, -1.0])
#: M_e = 2 e e^T - I: the parent axis in the child frame -> the child's direction in the parent frame
M_E = 2.0 * np.outer(E_AXIS, E_AXIS) - np.eye(3)


def normalize_field(dB: np.ndarray) -> np.ndarray:
    """dB / |dB| along the last axis (the amplitude-free input of f)."""
    dB = np.asarray(dB, dtype=float)
    return dB / np.linalg.norm(dB, axis=-1, keepdims=True)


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

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"W{i}": W for i, W in enumerate(self.weights)} | {f"b{i}": b for i, b in enumerate(self.biases)}
        meta = {"format_version": FORMAT_VERSION, **self.metadata}
        np.savez(path, input_mean=self.input_mean, input_std=self.input_std, metadata=np.array(json.dumps(meta)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "JointModel":
        path = require_file(path, "joint model", "an .npz artifact")
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["metadata"]))
            if meta.get("format_version") != FORMAT_VERSION:
                raise ValueError(f"joint model: expected format version {FORMAT_VERSION}, got {meta.get('format_version')!r}")
            n = len([k for k in z.files if k.startswith("W")])
            return cls(tuple(z[f"W{i}"] for i in range(n)), tuple(z[f"b{i}"] for i in range(n)),
                       z["input_mean"], z["input_std"], meta)
