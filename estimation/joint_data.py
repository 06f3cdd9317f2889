"""Training data of the joint model: (session, dB, label) triples, from the rig or a CSV file.

The label is the parent's hanging axis in the child frame: minus the
normalized stationary acceleration (the accelerometer reads +g along the
parent's up axis when the base is levelled). CSV format: ``docs/joint-model.md``.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdcr.estimation.coil_field import training_field
from tdcr.plants.files import require_file

CSV_COLUMNS = ("session", "dB_x_T", "dB_y_T", "dB_z_T", "accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2")


@dataclass(frozen=True, eq=False)
class JointDataset:
    session: np.ndarray   # (n,) int
    dB_S: np.ndarray      # (n, 3) T, receiver frame
    label: np.ndarray     # (n, 3) unit parent axis in the child frame

    def __post_init__(self) -> None:
        n = len(self.session)
        if self.dB_S.shape != (n, 3) or self.label.shape != (n, 3):
            raise ValueError(f"joint data: expected (n, 3) fields and labels for {n} sessions entries, "
                             f"got {self.dB_S.shape} and {self.label.shape}")

    def __len__(self) -> int:
        return len(self.session)

    def split(self, holdout_sessions: list[int]) -> tuple["JointDataset", "JointDataset"]:
        """(training, held-out) by whole sessions."""
        held = np.isin(self.session, holdout_sessions)
        pick = lambda m: JointDataset(self.session[m], self.dB_S[m], self.label[m])  # noqa: E731
        return pick(~held), pick(held)

    @classmethod
    def from_accel(cls, session: np.ndarray, dB_S: np.ndarray, accel_m_s2: np.ndarray) -> "JointDataset":
        a = np.asarray(accel_m_s2, dtype=float)
        return cls(np.asarray(session, dtype=np.int64), np.asarray(dB_S, dtype=float), -a / np.linalg.norm(a, axis=1, keepdims=True))

    @classmethod
    def from_rig(cls, samples) -> "JointDataset":
        """dB = m_on - b(t) per pose (b fitted linearly to the surrounding coil-off samples)."""
        dB = np.array([training_field(samples.t_on_s[i], samples.m_on_T[i], samples.t_off_s[i], samples.m_off_T[i])
                       for i in range(len(samples.session))])
        return cls.from_accel(samples.session, dB, samples.accel_m_s2)

    def to_csv(self, path: str | Path, accel_m_s2: np.ndarray | None = None) -> Path:
        """Write the rig format (the label stored as an acceleration direction, 9.81 m/s^2 long)."""
        path = Path(path)
        a = -self.label * 9.81 if accel_m_s2 is None else accel_m_s2
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(CSV_COLUMNS)
            for s, d, acc in zip(self.session, self.dB_S, a):
                w.writerow([int(s), *(f"{x:.9e}" for x in d), *(f"{x:.6f}" for x in acc)])
        return path

    @classmethod
    def from_csv(cls, path: str | Path) -> "JointDataset":
        path = require_file(path, "joint data", "a CSV file")
        try:
            return cls._read_csv(path)
        except UnicodeDecodeError as err:
            raise ValueError(f"joint data: expected UTF-8 text in {path}, got bytes that are not ({err.reason} at byte "
                             f"{err.start})") from None

    @classmethod
    def _read_csv(cls, path: Path) -> "JointDataset":
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = tuple(next(reader, ()))
            if header != CSV_COLUMNS:
                raise ValueError(f"joint data: expected the columns {', '.join(CSV_COLUMNS)}, got {', '.join(header) or 'none'}")
            rows = []
            for k, row in enumerate(reader, start=2):
                try:
                    rows.append([float(x) for x in row])
                except ValueError:
                    raise ValueError(f"joint data: expected numbers on line {k} of {path}, got {row}") from None
                if len(row) != len(CSV_COLUMNS):
                    raise ValueError(f"joint data: expected {len(CSV_COLUMNS)} values on line {k} of {path}, got {len(row)}")
        data = np.array(rows, dtype=float).reshape(-1, len(CSV_COLUMNS))
        return cls.from_accel(data[:, 0].astype(np.int64), data[:, 1:4], data[:, 4:7])
