"""A simulated OptiTrack Motive take of the simulated robot: the reference a real user scores against.

From the simulator's exact ground truth, the markers of a :class:`~tdcr.plants.mocap.MarkerMap` as
Motive would report them (docs/mocap.md gives every value and where it comes from):

* each marker stuck on by hand, ``placement_m`` off its place in the map (fixed for the take);
* per-frame jitter ``noise_m`` on every coordinate;
* markers hidden where the robot presses against an obstacle (a segment whose disk rim comes within
  ``contact_hide_m`` of it: the box of rocks hides it), behind the hand that holds a module (the marker on the
  hand's side), and now and then anywhere (dropouts of ``dropout_mean_s``, ``dropout_share`` of the time);
* Motive's own world: y up, its ground plane's origin and heading wherever the calibration square lay;
* Motive's own clock: frame k at k / ``rate_hz`` from the take's start, which lies ``clock_error_s``
  from where the user's sync puts it.

Only this module (in plants/sim) sees the truth; the importer reads the take it writes like any other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.mocap import MarkerMap, MarkerTake, world_to_up
from tdcr.plants.measurements import GroundTruth
from tdcr.plants.sim.model import Box


@dataclass(frozen=True)
class MotiveBehaviour:
    """How the simulated Motive sees the markers (docs/mocap.md, "The simulated reference")."""

    rate_hz: float = 100.0              # the paper's capture rate
    noise_m: float = 0.15e-3            # per coordinate, per frame
    placement_m: float = 1.0e-3         # per coordinate, per marker, fixed for the take
    contact_hide_m: float = 0.010       # a segment whose disk rim comes this close to an obstacle is hidden
    hand_hide_deg: float = 60.0         # markers within this of the hand's side of a held disk are hidden
    hand_turn_hz: float = 0.05          # the hand's side turns about the held disk this often
    dropout_share: float = 0.02         # of the time a marker is lost anywhere
    dropout_mean_s: float = 0.10        # mean length of one loss
    clock_error_s: float = 0.040        # the take's start is off the sync by up to this (uniform)


def _interpolate(truth: list[GroundTruth], t_s: np.ndarray) -> tuple[np.ndarray, Rotation]:
    """Pivots (T, N + 1, 3) and body rotations (T * (N + 1)) of the truth at times t_s (linear; nlerp)."""
    tt = np.array([g.t_s for g in truth])
    P = np.array([g.backbone_W for g in truth])
    Q = np.array([g.body_quat_xyzw for g in truth])
    t = np.clip(t_s, tt[0], tt[-1])
    i = np.clip(np.searchsorted(tt, t) - 1, 0, len(tt) - 2)
    w = ((t - tt[i]) / (tt[i + 1] - tt[i]))[:, None, None]
    p = (1 - w) * P[i] + w * P[i + 1]
    q0, q1 = Q[i], Q[i + 1]
    q1 = np.where(np.sum(q0 * q1, axis=2, keepdims=True) < 0, -q1, q1)
    q = (1 - w) * q0 + w * q1
    return p, Rotation.from_quat(q.reshape(-1, 4))


def _dropouts(rng: np.random.Generator, n_frames: int, n_markers: int, b: MotiveBehaviour) -> np.ndarray:
    """(T, M) True where a marker is lost: a two-state chain per marker with the stated share and mean gap."""
    dt = 1.0 / b.rate_hz
    p_end = min(1.0, dt / b.dropout_mean_s)
    p_start = p_end * b.dropout_share / max(1e-9, 1.0 - b.dropout_share)
    lost = np.zeros((n_frames, n_markers), dtype=bool)
    state = rng.random(n_markers) < b.dropout_share
    u = rng.random((n_frames, n_markers))
    for k in range(n_frames):
        state = np.where(state, u[k] >= p_end, u[k] < p_start)
        lost[k] = state
    return lost


def _box_distance_m(p_W: np.ndarray, box: Box) -> np.ndarray:
    """Distance of points (..., 3) from the box (0 inside)."""
    d = np.abs(p_W - np.asarray(box.center_W)) - np.asarray(box.half_size_m)
    return np.linalg.norm(np.maximum(d, 0.0), axis=-1)


def simulate_take(truth: list[GroundTruth], marker_map: MarkerMap, *, seed: int, t0_s: float | None = None,
                  obstacles: tuple[Box, ...] = (), held_modules: tuple[int, ...] = (), disk_radius_m: float = 0.025,
                  behaviour: MotiveBehaviour = MotiveBehaviour()) -> tuple[MarkerTake, dict]:
    """The take Motive would export of ``truth``, and what only the simulator knows of it.

    ``t0_s``: the robot time at which the user's sync puts the take's first frame (default: the truth's
    first stamp). ``disk_radius_m``: the segments' disk, for contact with ``obstacles``. Returns (take, facts): facts holds the true clock error (s), world heading (rad) and
    origin, and each frame's count of hidden segment markers, for the reference's own error budget.
    """
    if len(truth) < 2:
        raise ValueError(f"simulated mocap: expected at least 2 ground-truth records, got {len(truth)}")
    marker_map.check_robot(len(truth[0].backbone_W) - 1)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4D6F]))
    b = behaviour
    t0 = float(truth[0].t_s if t0_s is None else t0_s)
    n_frames = int(np.floor((truth[-1].t_s - t0) * b.rate_hz)) + 1
    take_t = np.arange(n_frames) / b.rate_hz
    clock_error = float(rng.uniform(-b.clock_error_s, b.clock_error_s))
    P, R = _interpolate(truth, t0 + take_t - clock_error)      # frame k shows the robot at t0 + tau_k - error
    n_bodies = P.shape[1]
    R = R.as_matrix().reshape(n_frames, n_bodies, 3, 3)

    bodies = [marker_map.base, *marker_map.segments]
    names = tuple(n for body in bodies for n in body.names)
    owner = np.array([k for k, body in enumerate(bodies) for _ in body.names])
    local = np.vstack([body.positions_m for body in bodies])
    local = local + b.placement_m * rng.standard_normal(local.shape)
    # body 0's markers hang off p_0, body i's off p_i
    m_W = P[:, owner] + np.einsum("tmij,mj->tmi", R[:, owner], local)

    hidden = _dropouts(rng, n_frames, len(names), b)
    hidden[:, owner == 0] = False                               # the base plate is in plain view
    for box in obstacles:
        near = _box_distance_m(P, box) < disk_radius_m + b.contact_hide_m      # (T, N + 1) per body
        hidden |= near[:, owner] & (owner > 0)[None, :]
    if held_modules:
        az_local = np.arctan2(local[:, 1], local[:, 0])
        phase0 = rng.uniform(-np.pi, np.pi, n_bodies)
        for i in held_modules:
            cols = np.flatnonzero(owner == i)
            if len(cols) < 2:                                   # a lone marker would be lost for good: leave it
                continue
            hand_az = phase0[i] + 2 * np.pi * b.hand_turn_hz * take_t
            off = np.angle(np.exp(1j * (az_local[cols][None, :] - hand_az[:, None])))
            hidden[:, cols] |= np.abs(off) < np.radians(b.hand_hide_deg)

    heading = float(rng.uniform(-np.pi, np.pi))
    origin_W = np.array([rng.uniform(0.2, 0.6), rng.uniform(-0.3, 0.3), rng.uniform(1.0, 1.5)])
    seen_W = Rotation.from_euler("z", heading).apply(m_W.reshape(-1, 3)).reshape(m_W.shape) + origin_W
    seen_W = seen_W + b.noise_m * rng.standard_normal(seen_W.shape)
    seen_W[hidden] = np.nan
    take = MarkerTake(take_t, names, world_to_up(seen_W, marker_map.up_axis), b.rate_hz, marker_map.up_axis)
    facts = {"clock_error_s": clock_error, "heading_rad": heading, "origin_W": origin_W,
             "hidden_share": float(np.mean(hidden[:, owner > 0]))}
    return take, facts
