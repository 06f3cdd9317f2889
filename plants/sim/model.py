"""The MuJoCo joint-chain model generated from a RobotConfig.

Body ``m{i}`` (i = 1..N) has its origin on pivot ``p_{i-1}`` and hangs along
its local -z; its joints all act at that pivot: an optional axial slide
(compression), two elastic hinges about local x and y (bending, no twist
between them) and an optional hinge about local z (twist). Its two disks sit
8 mm from each pivot (the 16 mm hourglass), its board 10 mm below the
pivot. Four spatial tendons run through holes on the routing radius in
every disk and end on the tip disk; each has a dead-band spring (length
spring range [0, rest]) so that it pulls when longer than its rest length
and goes slack, pushing nothing, when shorter. Each tendon starts on a spool
slider above the base: the servo winds it by raising the slider, all inside
MuJoCo (no per-step Python).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from tdcr.plants.robot import RobotConfig
from tdcr.plants.sim.spread import BoardSpread

#: MuJoCo's warnings go to this logger, not to MUJOCO_LOG.TXT in the working directory (the library's
#: default); the plant still reads MuJoCo's warning counters to detect a diverged simulation
LOG = logging.getLogger("tdcr.plants.sim.mujoco")
mujoco.set_mju_user_warning(LOG.warning)

#: spool slider: height of the tendon's end above the base holes at spool 0; it leaves
#: half a metre of tendon to wind in or pay out
SPOOL_HEIGHT_M = 0.5
#: Coulomb friction is regularized as implicit damping F / max(|w|, w0), renewed
#: every step (see plants.sim.plant): it breaks away at F and, held below F, a
#: joint creeps at w0 (Delta/F) at most; cheaper than MuJoCo's frictionloss rows
FRICTION_REG_SPEED = 2e-4  # rad/s for joints, m/s for spool sliders
#: tension at which a torque-off servo is back-driven (estimate: 272:1 spur gearbox)
BACKDRIVE_TENSION_N = 0.5
#: the servo as a position loop on its integrated goal velocity: 0.5 mm of lag
#: at 10 N, a ~30 Hz loop with the slider's 0.5 kg (numerical) armature,
#: overdamped; the current limit caps its force at the stall tension
SPOOL_KP_N_PER_M = 20000.0
SPOOL_KV_N_S_PER_M = 280.0
SPOOL_ARMATURE_KG = 0.5
#: torque off, the gearbox back-drives viscously (plus its Coulomb friction):
#: paying out 30 mm/s costs ~0.6 N of tension
SPOOL_FREE_DAMPING_N_S_PER_M = 20.0

#: stiffness of a hand's grip as a constraint time constant (soft: ~a hand)
HAND_TIMECONST_S = 0.05

#: physics step. The stiffest modes (a tendon on the distal module, ~50 Hz; the
#: armature-slowed axial slide and twist) stay inside the stability bound of
#: the implicit-in-velocity integrator at 4 ms, also with every joint at its
#: stop and the servo stalled (checked by the tests).
TIMESTEP_S = 0.004


@dataclass(frozen=True)
class Box:
    """An obstacle the estimator does not know of: a box in the world frame."""

    center_W: tuple[float, float, float]
    half_size_m: tuple[float, float, float]


@dataclass(frozen=True)
class SensorLayout:
    """Column indices into one step's ``sensordata`` row, each an index array."""

    accel: np.ndarray       # (N + 1, 3) specific force in each board frame
    gyro: np.ndarray        # (N + 1, 3)
    board_pos: np.ndarray   # (N + 1, 3) board site positions, world
    board_quat: np.ndarray  # (N + 1, 4) board site orientations, world, w x y z
    board_R: np.ndarray     # (N + 1, 3, 3) the same as R_WS: [b, :, c] holds column c (the board's c axis in W)
    pivots: np.ndarray      # (N + 1, 3) p_0..p_N, world
    body_quat: np.ndarray   # (N + 1, 4) bodies 0..N, w x y z
    tendon_len: np.ndarray  # (n_tendons,)
    spool_pos: np.ndarray   # (n_tendons,) slider position, m
    spool_vel: np.ndarray   # (n_tendons,)

    @classmethod
    def of(cls, model: mujoco.MjModel, config: RobotConfig) -> "SensorLayout":
        def cols(name: str) -> np.ndarray:
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            return model.sensor_adr[sid] + np.arange(model.sensor_dim[sid])

        nb, nt = config.n_boards, config.tendons.count
        return cls(
            np.array([cols(f"acc{i}") for i in range(nb)]), np.array([cols(f"gyr{i}") for i in range(nb)]),
            np.array([cols(f"bpos{i}") for i in range(nb)]), np.array([cols(f"bquat{i}") for i in range(nb)]),
            np.array([np.column_stack([cols(f"b{a}{i}") for a in "xyz"]) for i in range(nb)]),
            np.array([cols(f"pivot{i}") for i in range(nb)]), np.array([cols(f"body{i}") for i in range(nb)]),
            np.concatenate([cols(f"tlen{k}") for k in range(nt)]), np.concatenate([cols(f"spos{k}") for k in range(nt)]),
            np.concatenate([cols(f"svel{k}") for k in range(nt)]),
        )


@dataclass
class ModelIndex:
    """Ids into the compiled model, each an array over its items."""

    body_ids: np.ndarray          # (N + 1,) base then modules
    board_site_ids: np.ndarray    # (N + 1,)
    bend_qpos: np.ndarray         # (N, 2) qpos addresses of the x and y hinges
    bend_dof: np.ndarray          # (N, 2)
    bend_joint_ids: np.ndarray    # (N, 2)
    twist_qpos: np.ndarray        # (N,) or empty
    slide_qpos: np.ndarray        # (N,) or empty
    tendon_ids: np.ndarray        # (n_tendons,)
    spool_qpos: np.ndarray        # (n_tendons,) slider positions (m, winding positive)
    spool_dof: np.ndarray         # (n_tendons,)
    spool_actuators: np.ndarray   # (n_tendons,)
    payload_body: int
    sensors: "SensorLayout"
    hand_eq: np.ndarray           # (N,) equality ids of the hand grips on modules 1..N
    hand_mocap: np.ndarray        # (N,) mocap indices of the hand targets
    planar: bool = False
    obstacles: list[Box] = field(default_factory=list)


def _vec(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def _quat_wxyz(R: Rotation) -> str:
    x, y, z, w = R.as_quat()
    return _vec((w, x, y, z))


def build_mjcf(config: RobotConfig, spread: BoardSpread, *, planar: bool = False,
               obstacles: tuple[Box, ...] = ()) -> str:
    """The MJCF text of the robot with this spread.

    ``planar`` keeps only the hinges about y (and no twist), so that bending
    stays in the x-z plane, driven by tendons 0 (+x) and 2 (-x).
    """
    L = config.pivot_spacing_m
    half_joint = config.joint_height_m / 2
    disk_r = config.disk_diameter_m / 2
    t = config.disk_thickness_m
    r_t = config.tendons.routing_radius_m
    real = config.realism
    lim = np.degrees(config.bend_limit_rad)
    m = config.module_mass_kg
    # module inertia about its centre of mass: two disks at the ends plus the neck
    ixx = m * (disk_r**2 / 4 + (L / 2) ** 2 / 3)
    izz = m * disk_r**2 / 2
    angles = [2 * np.pi * k / config.tendons.count for k in range(config.tendons.count)]
    hole = [(r_t * np.cos(a), r_t * np.sin(a)) for a in angles]

    out = [
        '<mujoco model="tdcr">',
        f'<option timestep="{TIMESTEP_S}" integrator="implicitfast" gravity="0 0 -9.81"/>',
        '<compiler angle="degree" autolimits="true"/>',
        '<default>',
        f'  <joint stiffness="{config.joint_stiffness_Nm_per_rad}" damping="{config.joint_damping_Nms_per_rad}" '
        'frictionloss="0" solreflimit="0.008 1" '
        'solimplimit="0.95 0.995 0.0005"/>',  # a stiff stop: ~4 deg of yield at the 30 N stall
        '  <geom contype="2" conaffinity="0" friction="0.8 0.005 0.0001" solref="0.004 1"/>',
        '</default>',
        '<worldbody>',
        '  <light pos="0 0.4 0.4" dir="0 -1 -1"/>',
    ]
    # a hand target per module: a mocap body the module's centre of mass is
    # pulled to by a soft connect constraint, inactive until a hand grips
    for i in range(1, config.n_modules + 1):
        out.append(f'  <body name="hand{i}" mocap="true" pos="0 0 {-(i - 1) * L - L / 2}"/>')
    for i, box in enumerate(obstacles):
        out.append(f'  <geom name="obstacle{i}" type="box" pos="{_vec(box.center_W)}" size="{_vec(box.half_size_m)}" '
                   'contype="0" conaffinity="2" rgba="0.6 0.5 0.4 1"/>')
    # spools: each winds its tendon onto the servo horn; modelled as a slider
    # carrying the tendon's end straight above its base hole, moved by a
    # position servo on the integrated goal velocity (Dynamixel velocity mode)
    for k, (hx, hy) in enumerate(hole):
        out.append(f'  <body name="spool{k}" pos="{hx} {hy} {SPOOL_HEIGHT_M}" gravcomp="1">')
        out.append(f'    <joint name="spool{k}" type="slide" axis="0 0 1" stiffness="0" damping="0" '
                   f'armature="{SPOOL_ARMATURE_KG}"/>')
        out.append('    <geom type="sphere" size="0.002" mass="0.001" contype="0" conaffinity="0"/>')
        out.append(f'    <site name="t{k}_spool" pos="0 0 0"/>')
        out.append('  </body>')
    # base: fixed, pivot p_0 at the origin, its lower disk just above p_0
    out.append('  <body name="m0" pos="0 0 0">')
    out.append(f'    <geom type="cylinder" size="{disk_r} {t / 2}" pos="0 0 {half_joint + t / 2}" contype="0" rgba=".3 .3 .3 1"/>')
    out.append(f'    <site name="board0" pos="0 0 {L - config.board_below_pivot_m}" quat="{_quat_wxyz(spread.R_BS[0])}"/>')
    for k, (hx, hy) in enumerate(hole):
        out.append(f'    <site name="t{k}_0" pos="{hx} {hy} {half_joint + t / 2}"/>')
    indent = "    "
    for i in range(1, config.n_modules + 1):
        pos = "0 0 0" if i == 1 else f"0 0 {-L}"
        out.append(f'{indent}<body name="m{i}" pos="{pos}">')
        ind = indent + "  "
        com = -L / 2
        out.append(f'{ind}<inertial pos="0 0 {com}" mass="{m}" diaginertia="{ixx} {ixx} {izz}"/>')
        if real.axial_compression:
            # armature slows the stiff axial mode (to ~22 Hz) without changing its statics
            out.append(f'{ind}<joint name="slide{i}" type="slide" axis="0 0 1" stiffness="{real.axial_stiffness_N_per_m}" '
                       f'damping="200" frictionloss="0" armature="2" range="-0.003 0.003"/>')
        if not planar:
            out.append(f'{ind}<joint name="bx{i}" type="hinge" axis="1 0 0" range="{-lim} {lim}"/>')
        out.append(f'{ind}<joint name="by{i}" type="hinge" axis="0 1 0" range="{-lim} {lim}"/>')
        if real.twist and not planar:
            # armature (numerical, like the slide's): the tip module's own twist
            # inertia (~6e-6 kg m^2) against the tendons' twist stiffness would be
            # a ~500 rad/s mode, past the 4 ms step's stability bound
            out.append(f'{ind}<joint name="tw{i}" type="hinge" axis="0 0 1" stiffness="{real.twist_stiffness_Nm_per_rad}" '
                       f'frictionloss="0" armature="2e-5" range="-20 20"/>')
        out.append(f'{ind}<geom type="cylinder" size="{disk_r} {t / 2}" pos="0 0 {-half_joint - t / 2}" mass="0" rgba=".9 .6 .2 1"/>')
        out.append(f'{ind}<geom type="cylinder" size="{disk_r} {t / 2}" pos="0 0 {-(L - half_joint - t / 2)}" mass="0" rgba=".9 .6 .2 1"/>')
        out.append(f'{ind}<geom type="capsule" fromto="0 0 {-half_joint} 0 0 {half_joint - L}" size="0.004" mass="0" contype="0" rgba=".2 .5 .2 1"/>')
        out.append(f'{ind}<site name="board{i}" pos="0 0 {-config.board_below_pivot_m}" quat="{_quat_wxyz(spread.R_BS[i])}"/>')
        for k, (hx, hy) in enumerate(hole):
            out.append(f'{ind}<site name="t{k}_{i}a" pos="{hx} {hy} {-half_joint - t / 2}"/>')
            out.append(f'{ind}<site name="t{k}_{i}b" pos="{hx} {hy} {-(L - half_joint - t / 2)}"/>')
        indent = ind
    out.append(f'{indent}<body name="payload" pos="0 0 {-L}">')
    out.append(f'{indent}  <inertial pos="0 0 -0.01" mass="1e-6" diaginertia="1e-9 1e-9 1e-9"/>')
    out.append(f'{indent}</body>')
    for i in range(config.n_modules, -1, -1):  # close m_N .. m_0
        out.append("  " * (i + 2) + "</body>")
    out.append('</worldbody>')
    out.append('<tendon>')
    for k in range(config.tendons.count):
        out.append(f'  <spatial name="tendon{k}" stiffness="{config.tendons.stiffness_N_per_m}" springlength="0 1" width="0.0008">')
        out.append(f'    <site site="t{k}_spool"/>')
        out.append(f'    <site site="t{k}_0"/>')
        for i in range(1, config.n_modules + 1):
            out.append(f'    <site site="t{k}_{i}a"/>')
            out.append(f'    <site site="t{k}_{i}b"/>')
        out.append('  </spatial>')
    out.append('</tendon>')
    out.append('<equality>')
    for i in range(1, config.n_modules + 1):
        out.append(f'  <connect name="hand{i}" body1="m{i}" body2="hand{i}" anchor="0 0 {-L / 2}" active="false" '
                   f'solref="{HAND_TIMECONST_S} 1"/>')
    out.append('</equality>')
    out.append('<actuator>')
    stall = config.spool.stall_tension_N
    for k in range(config.tendons.count):
        out.append(f'  <intvelocity name="spool{k}" joint="spool{k}" kp="{SPOOL_KP_N_PER_M}" kv="{SPOOL_KV_N_S_PER_M}" '
                   f'actrange="-1 1" forcelimited="true" forcerange="{-stall} {stall}"/>')
    out.append('</actuator>')
    out.append('<sensor>')
    # everything the sensor models and the ground truth read, recorded every step
    for i in range(config.n_boards):
        out.append(f'  <accelerometer name="acc{i}" site="board{i}"/>')
        out.append(f'  <gyro name="gyr{i}" site="board{i}"/>')
        out.append(f'  <framepos name="bpos{i}" objtype="site" objname="board{i}"/>')
        out.append(f'  <framequat name="bquat{i}" objtype="site" objname="board{i}"/>')
        for axis in "xyz":
            out.append(f'  <frame{axis}axis name="b{axis}{i}" objtype="site" objname="board{i}"/>')
    for i in range(1, config.n_modules + 1):
        out.append(f'  <framepos name="pivot{i - 1}" objtype="xbody" objname="m{i}"/>')
    out.append(f'  <framepos name="pivot{config.n_modules}" objtype="xbody" objname="payload"/>')
    for i in range(config.n_boards):
        out.append(f'  <framequat name="body{i}" objtype="xbody" objname="m{i}"/>')
    for k in range(config.tendons.count):
        out.append(f'  <tendonpos name="tlen{k}" tendon="tendon{k}"/>')
        out.append(f'  <jointpos name="spos{k}" joint="spool{k}"/>')
        out.append(f'  <jointvel name="svel{k}" joint="spool{k}"/>')
    out.append('</sensor>')
    out.append('</mujoco>')
    return "\n".join(out)


def compile_model(config: RobotConfig, spread: BoardSpread, *, planar: bool = False,
                  obstacles: tuple[Box, ...] = ()) -> tuple[mujoco.MjModel, ModelIndex]:
    """Compile the model and index its parts."""
    model = mujoco.MjModel.from_xml_string(globals()["build_mjcf"](config, spread, planar=planar, obstacles=obstacles))
    n = config.n_modules
    name = lambda kind, s: mujoco.mj_name2id(model, kind, s)  # noqa: E731
    J = mujoco.mjtObj.mjOBJ_JOINT
    body_ids = np.array([name(mujoco.mjtObj.mjOBJ_BODY, f"m{i}") for i in range(n + 1)])
    sites = np.array([name(mujoco.mjtObj.mjOBJ_SITE, f"board{i}") for i in range(n + 1)])
    bend_j = np.array([[name(J, f"bx{i}") if not planar else -1, name(J, f"by{i}")] for i in range(1, n + 1)])
    bend_qpos = np.where(bend_j >= 0, model.jnt_qposadr[np.maximum(bend_j, 0)], -1)
    bend_dof = np.where(bend_j >= 0, model.jnt_dofadr[np.maximum(bend_j, 0)], -1)
    tw = [name(J, f"tw{i}") for i in range(1, n + 1)]
    sl = [name(J, f"slide{i}") for i in range(1, n + 1)]
    twist_qpos = np.array([model.jnt_qposadr[j] for j in tw if j >= 0], dtype=int)
    slide_qpos = np.array([model.jnt_qposadr[j] for j in sl if j >= 0], dtype=int)
    tendons = np.array([name(mujoco.mjtObj.mjOBJ_TENDON, f"tendon{k}") for k in range(config.tendons.count)])
    layout = SensorLayout.of(model, config)
    hand_eq = np.array([name(mujoco.mjtObj.mjOBJ_EQUALITY, f"hand{i}") for i in range(1, n + 1)])
    hand_mocap = np.array([model.body_mocapid[name(mujoco.mjtObj.mjOBJ_BODY, f"hand{i}")] for i in range(1, n + 1)])
    payload = name(mujoco.mjtObj.mjOBJ_BODY, "payload")
    spool_j = [name(J, f"spool{k}") for k in range(config.tendons.count)]
    spool_qpos = np.array([model.jnt_qposadr[j] for j in spool_j])
    spool_dof = np.array([model.jnt_dofadr[j] for j in spool_j])
    spool_act = np.array([name(mujoco.mjtObj.mjOBJ_ACTUATOR, f"spool{k}") for k in range(config.tendons.count)])
    index = ModelIndex(body_ids, sites, bend_qpos, bend_dof, bend_j, twist_qpos, slide_qpos, tendons, spool_qpos,
                       spool_dof, spool_act, payload, layout, hand_eq, hand_mocap, planar, list(obstacles))
    return model, index
