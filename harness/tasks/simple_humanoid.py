"""rllab's simple humanoid, made from gymnasium's full humanoid by editing it with `mujoco.MjSpec`.

The paper's Humanoid is rllab's `simple_humanoid.xml` (rllab commit b3a2899): the full humanoid
without the abdomen joints, the hips' z rotation and the elbows (lower arms and hands removed),
so 17 qpos, 16 qvel and 10 motors. Every number below is rllab's, set on gymnasium's bundled model
at load time (no model file is copied):

- joints: the defaults armature 1, damping 1 on every hinge (gymnasium: 0.006-0.02 and 5 at the
  hips); rllab's ranges (radians), axes, stiffnesses and the knee's anchor; joint margin 0.01;
- bodies: rllab's explicit masses and inertias (gymnasium derives them from its geoms), the feet's
  from their spheres as in rllab; the abdomen, with its joints gone, becomes one rigid part whose
  frame is rllab's pelvis;
- geoms: rllab's sizes (thighs, shins and upper arms differ), condim 3, margin 0.1, friction
  1 0.5 0.5 (floor too), and no collisions between the robot's own parts (conaffinity 0);
- motors: hips and knees ±100, shoulders ±20, gear 1 (set by `harness.tasks.rllab` like every
  task's torques); the hip-knee tendons, which rllab does not have, are removed;
- solver: MuJoCo's defaults, as rllab sets none (gymnasium: PGS, 50 iterations).

Left different: MuJoCo 1.31 (rllab's simulator) against today's MuJoCo, whose contact model and
margin semantics changed since; listed in the README.
"""

from __future__ import annotations

import math

import mujoco

# Removed with their motors (rllab comments them out).
REMOVED_JOINTS = ("abdomen_z", "abdomen_y", "abdomen_x", "right_hip_z", "left_hip_z", "right_elbow", "left_elbow")
REMOVED_BODIES = ("right_lower_arm", "left_lower_arm")

# rllab joint name -> (gymnasium joint, axis, range in radians, stiffness); all hinges.
JOINTS = {
    "right_hip1": ("right_hip_x", (1, 0, 0), (-0.15, 0.0872665), 10.0),
    "right_hip3": ("right_hip_y", (0, 1, 0), (-1.91986, 0.174533), 20.0),
    "right_knee": ("right_knee", (0, -1, 0), (-1.3, -0.0349066), 0.0),
    "left_hip1": ("left_hip_x", (-1, 0, 0), (-0.15, 0.0872665), 10.0),
    "left_hip3": ("left_hip_y", (0, 1, 0), (-1.91986, 0.174533), 20.0),
    "left_knee": ("left_knee", (0, -1, 0), (-1.3, -0.0349066), 0.0),
    "right_shoulder1": ("right_shoulder1", (0, -0.707107, 0.707107), (-1.0472, 0.785398), 1.0),
    "right_shoulder2": ("right_shoulder2", (0.816497, 0.408248, 0.408248), (-0.785398, 0.785398), 1.0),
    "left_shoulder1": ("left_shoulder1", (0, 0.707107, 0.707107), (-1.0472, 0.785398), 1.0),
    "left_shoulder2": ("left_shoulder2", (0.816497, -0.408248, 0.408248), (-0.785398, 0.785398), 1.0),
}
KNEE_ANCHOR = (0.0, 0.0, 0.05)  # gymnasium: 0 0 0.02

# rllab's torque limits (ctrlrange ±limit, gear 1), keyed by gymnasium's joint names.
TORQUES = {JOINTS[j][0]: (20.0 if "shoulder" in j else 100.0) for j in JOINTS}

# body -> (mass, inertial position, inertial quaternion, diagonal inertia), rllab's <inertial>.
# gymnasium's "lwaist" body carries rllab's pelvis inertial; its "pelvis" body, welded to it at
# the same frame, carries none (the two are one rigid part, as rllab's pelvis is).
_Q_THIGH_R, _Q_THIGH_L = (0.999892, 0.0147011, 0, 0), (0.999892, -0.0147011, 0, 0)
_Q_ARM_R, _Q_ARM_L = (0.888074, -0.325058, -0.325058, 0), (0.888074, 0.325058, -0.325058, 0)
INERTIALS = {
    "torso": (8.32208, (0, 0, 0.0403624), (1, 0, 0, 0), (0.159056, 0.147471, 0.0330627)),
    "lwaist": (7.88854, (-0.0148387, 0, 0.0387097), (0.997805, 0, 0.0662273, 0), (0.0795697, 0.0619562, 0.0449816)),
    "right_thigh": (5.37761, (0, 0.005, -0.17), _Q_THIGH_R, (0.0792387, 0.0792387, 0.0113602)),
    "left_thigh": (5.37761, (0, -0.005, -0.17), _Q_THIGH_L, (0.0792387, 0.0792387, 0.0113602)),
    "right_shin": (3.10016, (0, 0, -0.181), (1, 0, 0, 0), (0.045501, 0.045501, 0.00372174)),
    "left_shin": (3.10016, (0, 0, -0.181), (1, 0, 0, 0), (0.045501, 0.045501, 0.00372174)),
    "right_upper_arm": (1.59406, (0.08, -0.08, -0.08), _Q_ARM_R, (0.0139972, 0.0139972, 0.00127525)),
    "left_upper_arm": (1.59406, (0.08, 0.08, -0.08), _Q_ARM_L, (0.0139972, 0.0139972, 0.00127525)),
}
PELVIS_FRAME = ((0.0, 0.0, -0.425), (0.999998, 0.0, -0.002, 0.0))  # rllab's pelvis, in the torso's frame

# Capsules: geom -> (radius, half-length, position, quaternion) in its body's frame (rllab's).
_Q_Y = (0.707107, 0.707107, 0, 0)  # a capsule along y
CAPSULES = {
    "torso1": (0.07, 0.07, (0, 0, 0), _Q_Y),
    "uwaist": (0.06, 0.06, (0, 0, -0.12), _Q_Y),
    "lwaist": (0.06, 0.06, (0, 0, 0.15), _Q_Y),
    "butt": (0.09, 0.07, (-0.02, 0, 0), _Q_Y),
    "right_thigh1": (0.065, 0.170074, (0, 0.005, -0.17), _Q_THIGH_R),
    "left_thigh1": (0.065, 0.170074, (0, -0.005, -0.17), _Q_THIGH_L),
    "right_shin1": (0.049, 0.181, (0, 0, -0.181), (1, 0, 0, 0)),
    "left_shin1": (0.049, 0.181, (0, 0, -0.181), (1, 0, 0, 0)),
    "right_uarm1": (0.04, 0.2, (0.08, -0.08, -0.08), _Q_ARM_R),
    "left_uarm1": (0.04, 0.2, (0.08, 0.08, -0.08), _Q_ARM_L),
}
GEOM_MARGIN, GEOM_FRICTION = 0.1, (1.0, 0.5, 0.5)


def to_simple_humanoid(spec: mujoco.MjSpec) -> None:
    """Edit gymnasium's humanoid.xml (loaded in `spec`) into rllab's simple humanoid."""
    for name in REMOVED_JOINTS:
        spec.delete(spec.joint(name))
    for name in REMOVED_BODIES:
        spec.delete(spec.body(name))
    for actuator in list(spec.actuators):
        if actuator.target in REMOVED_JOINTS:
            spec.delete(actuator)
    for tendon in list(spec.tendons):
        spec.delete(tendon)

    spec.compiler.degree = False  # every remaining range is set below, in radians
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.iterations = 100

    for joint in spec.joints:
        if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
            joint.armature, joint.margin = 1.0, 0.01
            joint.damping = [1.0, 0.0, 0.0]  # MuJoCo 4: linear, then higher-order coefficients
    for name, axis, limits, stiffness in JOINTS.values():
        joint = spec.joint(name)
        joint.axis, joint.range, joint.stiffness = list(axis), list(limits), [stiffness, 0.0, 0.0]
        if name.endswith("knee"):
            joint.pos = list(KNEE_ANCHOR)

    # The abdomen: gymnasium's lwaist and pelvis bodies, jointless now, placed at rllab's pelvis.
    lwaist, pelvis = spec.body("lwaist"), spec.body("pelvis")
    lwaist.pos, lwaist.quat = list(PELVIS_FRAME[0]), list(PELVIS_FRAME[1])
    pelvis.pos, pelvis.quat = [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]
    for name, (mass, ipos, iquat, inertia) in INERTIALS.items():
        body = spec.body(name)
        body.explicitinertial = True
        body.mass, body.ipos, body.iquat, body.inertia = mass, list(ipos), list(iquat), list(inertia)
    pelvis.explicitinertial = True
    pelvis.mass, pelvis.inertia = 0.0, [0.0, 0.0, 0.0]

    for geom in spec.geoms:
        geom.margin, geom.friction, geom.condim = GEOM_MARGIN, list(GEOM_FRICTION), 3
        if geom.name != "floor":
            geom.conaffinity = 0
    for name, (radius, half, pos, quat) in CAPSULES.items():
        geom = spec.geom(name)
        geom.fromto = [math.nan] * 6
        geom.size = [radius, half, 0.0]
        geom.pos, geom.quat = list(pos), list(quat)
