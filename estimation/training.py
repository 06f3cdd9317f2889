"""Training the joint model f with torch: cosine loss on normalized dB, held out by whole sessions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tdcr.estimation.joint_data import JointDataset
from tdcr.estimation.joint_model import JointModel, normalize_field


def angular_errors_deg(pred: np.ndarray, label: np.ndarray) -> np.ndarray:
    """Angle between predicted and labelled unit vectors, deg (n,)."""
    c = np.clip(np.sum(pred * label, axis=1) / (np.linalg.norm(pred, axis=1) * np.linalg.norm(label, axis=1)), -1, 1)
    return np.degrees(np.arccos(c))


@dataclass(frozen=True)
class TrainingReport:
    train_samples: int
    holdout_samples: int
    holdout_sessions: tuple[int, ...]
    holdout_median_deg: float
    holdout_rms_deg: float
    holdout_p95_deg: float
    train_median_deg: float
    epochs: int

    def as_dict(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else list(v) if isinstance(v, tuple) else v)
                for k, v in self.__dict__.items()}


def train_joint_model(data: JointDataset, *, holdout_sessions: list[int], hidden: tuple[int, ...] = (64, 64),
                      epochs: int = 200, lr: float = 3e-3, batch: int = 256, seed: int = 0,
                      progress=None) -> tuple[JointModel, TrainingReport]:
    """Fit f by minimizing 1 - f(dB)^T a_hat (the paper's cosine loss); report on held-out sessions."""
    import torch

    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"training: expected at least 1 epoch, got {epochs!r} (an untrained model is no model)")
    train, held = data.split(holdout_sessions)
    if len(train) == 0 or len(held) == 0:
        raise ValueError(f"training: expected samples both in and out of the held-out sessions {holdout_sessions}, "
                         f"got {len(train)} and {len(held)}")
    torch.manual_seed(seed)
    x = normalize_field(train.dB_S)
    mean, std = x.mean(axis=0), x.std(axis=0) + 1e-9
    X = torch.tensor((x - mean) / std, dtype=torch.float64)
    Y = torch.tensor(train.label, dtype=torch.float64)
    layers: list[torch.nn.Module] = []
    width = 3
    for h in hidden:
        layers += [torch.nn.Linear(width, h, dtype=torch.float64), torch.nn.Tanh()]
        width = h
    layers.append(torch.nn.Linear(width, 3, dtype=torch.float64))
    net = torch.nn.Sequential(*layers)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    gen = torch.Generator().manual_seed(seed)
    for epoch in range(epochs):
        perm = torch.randperm(len(X), generator=gen)
        for start in range(0, len(X), batch):
            idx = perm[start:start + batch]
            out = torch.nn.functional.normalize(net(X[idx]), dim=1)
            loss = (1.0 - (out * Y[idx]).sum(dim=1)).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
        if progress is not None:
            progress(epoch + 1, float(loss))
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    model = JointModel(tuple(m.weight.detach().numpy().copy() for m in linears),
                       tuple(m.bias.detach().numpy().copy() for m in linears), mean, std)
    err_h = angular_errors_deg(model.predict(held.dB_S), held.label)
    err_t = angular_errors_deg(model.predict(train.dB_S), train.label)
    report = TrainingReport(len(train), len(held), tuple(int(s) for s in holdout_sessions), float(np.median(err_h)),
                            float(np.sqrt(np.mean(err_h**2))), float(np.percentile(err_h, 95)), float(np.median(err_t)), epochs)
    # the training cap: the largest bend the model saw (its labels' angle from the child's axis e = -z), so that
    # an observer can refuse fixes past it (the 99.5th percentile: a stray label does not widen it)
    cap = float(np.percentile(np.arccos(np.clip(-train.label[:, 2], -1.0, 1.0)), 99.5))
    meta = {"hidden": list(hidden), "epochs": epochs, "seed": seed, "report": report.as_dict(),
            "training_cap_rad": round(cap, 6),
            "input": "coil field dB in the receiver board frame (T), normalized inside f",
            "output": "unit parent axis e = -z in the child board frame; u_m = R_{i-1} M_e f(A W dB)"}
    return JointModel(model.weights, model.biases, mean, std, meta), report


def torch_forward(model: JointModel, dB_S: np.ndarray) -> np.ndarray:
    """The same forward pass in torch (to check the numpy hot path against)."""
    import torch

    h = torch.tensor((normalize_field(dB_S) - model.input_mean) / model.input_std, dtype=torch.float64)
    for i, (W, b) in enumerate(zip(model.weights, model.biases)):
        h = h @ torch.tensor(W).T + torch.tensor(b)
        if i < len(model.weights) - 1:
            h = torch.tanh(h)
    return torch.nn.functional.normalize(h, dim=1).numpy()
