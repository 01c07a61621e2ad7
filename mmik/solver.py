"""Momentum-mapped IK (supplement eq. 9): one full-body pose per frame, damped least squares.

E(x) = sum_jk w_c ||C^jk(x) - c_target^jk||^2                  (contact points)
     + w_g ||I_f^-1 J_m (x - x_bar)||^2                         (momentum-mapped pose)
     + ||I_f^-1 J_m x_dot - v_target||^2_W                      (centroidal velocity)
     + w_p ||v_p - N_p (J_p - J_com) x_dot||_+^2                 (push; one-sided)
     + w_h sum_h ||H^h(x) - h_target^h||^2                        (hands on a box)
     + w_v ||x_dot - x_bar_dot||^2 + w_r ||x - x_bar||^2         (regularisers)
     + w_s ||S (x - x_bar)||^2                                   (posture prior)
     + sum_i ||h(x_i, y_i) - z_i||_+^2                           (bodies above the ground)
subject to the joint limits of ``mmik.limits`` (hinges one-sided, spherical joints in
cones). x - x_bar = ``pin.difference(x_bar, x)`` (tangent at x_bar), x_dot the backward
difference ``pin.difference(x_prev, x) / dt``, ||r||_+ = max(r, 0).

Weights (departures from the supplement's single contact and momentum weights, each
measured on the shipped policies, docs/mmik.md): w_c is 10 for a foot in stance and 1
in swing (with one weight the momentum terms slid the stance feet: walk_push's median
stance sliding 6.9 cm/s against the clip's 3.4; now 1.3). W = diag(w_m 1, w_a 1) with
w_m = 8e-3 on the COM velocity (m/s) and w_a = 2e-4 on the average angular velocity
(rad/s), w_a = w_m (0.16 m)^2: an angular error w moves points 0.16 m from the COM
(about the trunk's radius of gyration) at 0.16 w m/s. With w_a = w_m, raising w_m to
follow the COM velocity made the limbs chase the SRB's angular velocity (a rigid body's,
which an articulated one cannot match frame by frame): at w_m = w_a = 1e-2 walk_push's
jerk went 1.5x the clip's and the run's feet 1.1 cm into the ground; at w_m = w_a =
1e-3 the COM velocity was 4-7x the clip floor's error from its target.

The push term is taken relative to the COM (J_com, the linear rows of I_f^-1 J_m): a
push moves the whole SRB, and the full body follows the SRB through the other terms,
so what the push term adds is the pushed point moving *ahead of the COM* along the
force N_p, at least v_p = ``push_speed_mps_per_n`` times the force's magnitude (the
supplement's threshold in proportion to the force). S selects the posture coordinates
(the pelvis' orientation and the spine joints, ``posture_coordinates``): without it
the trunk is the cheapest way to meet the momentum terms and sways at several times
the clip's angular speed. The last term (not in the supplement) keeps every body's
collision shapes (``mmik.body_shapes.shape_levers``: e.g. the DeepMimic foot box's
corners, points along a shin's capsule) above the terrain h: the contact points are the
sole's centre line only, and a foot rolled about it puts a box edge 5 cm into the
ground; when the SRB sinks low (a stumble) a knee otherwise goes into it. Its weight
grows with the depth: ``MMIKWeights.ground`` (10) on the depth, ``ground_deep`` (100)
on what lies beyond ``ground_slack_m`` (3 mm, less than the clips' own toe dips). At
10 throughout, run_steer's feet went 3.3 cm into flat ground in a stumble; at 100
throughout, 0.2 cm, but the feet's small dips at heel strike and toe-off were pushed
out frame by frame, raising walk_push's joint jerk from 1.2x the clip's to 1.6x. A body
takes part in a frame when its shapes can come within ``GROUND_ACTIVE_M`` of the
terrain at the frame's starting pose (the feet always).

Each iteration stacks the weighted residuals r and their Jacobian J at x (I_f^-1 J_m
taken once per frame at its starting pose; the difference Jacobians from
``pin.dDifference``; the contact and ground points', LOCAL_WORLD_ALIGNED, all in one
product off ``data.J`` (``point_map``), the pushed and hand points' from
``getFrameJacobian``) and solves
(J^T J + lambda diag) delta = -J^T r (Levenberg-Marquardt). Hinges at a bound that the
gradient pushes further out are held fixed for the step (projected Newton); the step
is taken with ``pin.integrate`` and projected into the limits; it is kept only if E
decreases (then lambda shrinks by Nielsen's rule, by how well the model predicted the
decrease; else it grows and the step is retried). A frame has converged when the next
step would be below ``step_tolerance`` or the linearised model predicts a decrease of
E below ``cost_tolerance`` relative; frames are warm-started from the previous solution.
Units: residuals in m, m/s and rad/s, rad or m per coordinate; weights are factors on
those squares.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import get_lapack_funcs

from mmik.body_shapes import Shape, body_shapes, shape_levers
from mmik.centroidal import centroidal_map
from mmik.ground import GroundFn, flat_ground
from mmik.limits import JointLimits, past_limits, project
from srb_env.character import Character

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: Ground points less than this above the ground enter the linearisation with a zero
#: residual: the step's model then keeps them from going through (without it, steps
#: that push a point just above the ground below it are rejected one after another).
SOLE_MARGIN_M = 0.01
#: A body whose shapes can come this close to the terrain at a frame's starting pose
#: (joint height minus its reach above the terrain under the joint) takes part in the
#: ground term for that frame: the iterations move a body by centimetres, and bumps
#: between the joint and its farthest point are covered by the slack.
GROUND_ACTIVE_M = 0.3
#: A joint this close to a limit (rad) counts as on it (the projected-Newton hold).
LIMIT_SLACK_RAD = 1e-6
#: Frame names of the hands (their wrists), matched case-insensitively; the side from
#: "left"/"right" or a leading l/r.
HAND_NAME = re.compile(r"wrist|hand", re.IGNORECASE)
#: Joint names that make the spine (for the posture prior), matched case-insensitively.
SPINE_NAME = re.compile(r"spine|chest|torso|back|abdomen|waist|thorax|neck", re.IGNORECASE)


@dataclass(frozen=True)
class MMIKWeights:
    """Weights of eq. 9 (a swing foot's contact points weigh 1).

    Attributes:
        stance: w_c, on the contact points of a foot in stance.
        momentum_pose: w_g, on the COM displacement (m) and average rotation (rad) that
            the change from x_bar to x would cause.
        centroidal_velocity: w_m, on the centroidal velocity error's linear rows (m/s).
        centroidal_angular_velocity: on its angular rows (rad/s).
        push: w_p, on the pushed point's speed shortfall along the force (m/s).
        velocity: w_v, on x_dot - x_bar_dot per coordinate (m/s, rad/s).
        pose: w_r, on x - x_bar per coordinate (m, rad).
        posture: w_s, on x - x_bar of the pelvis orientation and spine joints (rad).
        ground: on the depth of a body's point below the terrain (m).
        ground_deep: on the depth beyond ``ground_slack_m`` (m), in place of ``ground``.
        ground_slack_m: the depth from which ``ground_deep`` applies (m).
        hands: w_h, on a hand's distance from its target on a box's face (m).
    """

    stance: float = 10.0
    momentum_pose: float = 0.1
    centroidal_velocity: float = 8e-3
    centroidal_angular_velocity: float = 2e-4
    push: float = 0.1
    velocity: float = 1e-5
    pose: float = 1e-3
    posture: float = 0.1
    ground: float = 10.0
    ground_deep: float = 100.0
    ground_slack_m: float = 0.003
    hands: float = 3.0


@dataclass(frozen=True)
class SolverParams:
    """Iteration settings.

    Attributes:
        max_iterations: iterations per frame at most (a frame that needs more is
            reported as not converged).
        step_tolerance: converged when the next step's largest coordinate is below
            this (m or rad).
        cost_tolerance: converged when the next step's predicted decrease of E (by the
            linearised model) is below this share of E.
        damping: initial Levenberg-Marquardt lambda (times the normal matrix's diagonal
            plus 1e-9).
        push_speed_mps_per_n: v_p = this times the push force's magnitude.
    """

    max_iterations: int = 30
    step_tolerance: float = 1e-3
    cost_tolerance: float = 1e-2
    damping: float = 1e-4
    push_speed_mps_per_n: float = 4e-3


@dataclass(frozen=True)
class FrameTargets:
    """What eq. 9 asks of one frame (``mmik.targets``).

    Attributes:
        pose: (nq,) x_bar; pose_vel: (nv,) x_bar_dot.
        contact_points_m: (F, K, 3) contact targets, world.
        centroidal_vel: (6,) [m/s, rad/s] target, world.
        push_force_n: (3,) external force (zero: no push term).
        push_frame: frame id of the pushed point, or None.
        stance: (F,) feet in stance (their points weigh ``MMIKWeights.stance``); None:
            every foot weighs as in swing.
        hand_points_m: (2, 3) targets of the left and right hand (on a box's face,
            world), or None: no hand term.
    """

    pose: np.ndarray
    pose_vel: np.ndarray
    contact_points_m: np.ndarray
    centroidal_vel: np.ndarray
    push_force_n: np.ndarray
    push_frame: int | None
    stance: np.ndarray | None = None
    hand_points_m: np.ndarray | None = None


@dataclass(frozen=True)
class FootPoints:
    """The contact points of one foot that eq. 9 reads.

    Attributes:
        joint_id: the foot's joint (its contact frames' parent joint).
        contact_ids: (K,) frame ids of its contact points (the C^jk).
    """

    joint_id: int
    contact_ids: tuple[int, ...]


@dataclass(frozen=True)
class GroundPoints:
    """The points of one body that the ground term keeps above the terrain.

    Attributes:
        joint_id: the body's joint.
        lever_m: (S, 3) points in the joint frame (``mmik.body_shapes.shape_levers``).
        drop_m: (S,) how far each point's shape reaches below it in world z (m).
        reach_m: the farthest any shape reaches from the joint (m).
    """

    joint_id: int
    lever_m: np.ndarray
    drop_m: np.ndarray
    reach_m: float


@dataclass(frozen=True)
class _NearGround:
    """The bodies of one frame's ground term (every foot's among them), with the points
    read off them: the C contact points first, then the bodies' ground points.

    Attributes:
        joint_ids: (B,) the bodies' joints.
        lever_h: (C + P, 4) the points in their joint's frame, homogeneous (m).
        body: (C + P,) which of the B bodies each point belongs to.
        support: (C + P, nv) 1 on the velocity coordinates that move each point's body.
        drop_m: (P,) how far each ground point's shape reaches below it (m).
        n_contacts: C.
    """

    joint_ids: tuple[int, ...]
    lever_h: np.ndarray
    body: np.ndarray
    support: np.ndarray
    drop_m: np.ndarray
    n_contacts: int

    @staticmethod
    def of(
        bodies: list[GroundPoints],
        support: np.ndarray,
        contact_joints: np.ndarray,
        contact_lever_m: np.ndarray,
    ) -> _NearGround:
        """Stacked from ``bodies``, with the ``support`` rows (njoints, nv) of their joints
        and the contact points at ``contact_lever_m`` (C, 3) on ``contact_joints`` (C,)."""
        joint_ids = tuple(b.joint_id for b in bodies)
        ground_body = np.repeat(np.arange(len(bodies)), [len(b.lever_m) for b in bodies])
        contact_body = np.array([joint_ids.index(int(j)) for j in contact_joints], dtype=int)
        body = np.concatenate([contact_body, ground_body])
        lever = np.concatenate([contact_lever_m, *(b.lever_m for b in bodies)])
        return _NearGround(
            joint_ids,
            np.hstack([lever, np.ones((len(lever), 1))]),
            body,
            support[np.array(joint_ids)[body]],
            np.concatenate([b.drop_m for b in bodies]),
            len(contact_body),
        )


def support_mask(model: pin.Model) -> np.ndarray:
    """(njoints, nv): 1.0 on the velocity coordinates of each joint's supporting chain
    (the columns of ``data.J`` that move that joint's body), else 0.0."""
    mask = np.zeros((model.njoints, model.nv))
    for j in range(1, model.njoints):
        for k in model.supports[j][1:]:  # the universe has no coordinates
            joint = model.joints[k]
            mask[j, joint.idx_v : joint.idx_v + joint.nv] = 1.0
    return mask


def _point_map_basis() -> np.ndarray:
    """(12, 6) B with ``B @ data.J`` the rows of ``point_map``: for k = x, y, z the rows
    -[e_k]x J_ang (the part of -[p]x J_ang linear in p_k), then J_lin."""
    basis = np.zeros((4, 3, 6))
    for k in range(3):
        e_k = np.eye(3)[k]
        basis[k, :, 3:] = -np.cross(e_k, np.eye(3), axisb=0, axisc=0)  # (e_k x w) = C w
    basis[3, :, :3] = np.eye(3)
    return basis.reshape(12, 6)


_POINT_MAP_BASIS = _point_map_basis()


def point_map(jac_world: np.ndarray) -> np.ndarray:
    """(4, 3 nv) M such that ``[p, 1] @ M``, reshaped (3, nv) and restricted to the
    body's chain, is the LOCAL_WORLD_ALIGNED Jacobian of a body-fixed point at p (world,
    m), from ``data.J`` (6, nv) after ``computeJointJacobians`` (world-frame spatial
    Jacobians): J_p = J_lin - [p]x J_ang is linear in p, so one product gives every
    point's Jacobian (what ``getFrameJacobian`` gives for one frame)."""
    return (_POINT_MAP_BASIS @ jac_world).reshape(4, -1)


def foot_points(character: Character) -> list[FootPoints]:
    """Per foot: its contact frames and the joint they hang from.

    Raises:
        ValueError: a foot whose contact frames hang from different joints.
    """
    model = character.model
    out = []
    for foot, ids in zip(character.feet, character.contact_frame_ids(), strict=True):
        joints = {int(model.frames[int(f)].parentJoint) for f in ids}
        if len(joints) != 1:
            raise ValueError(f"foot {foot.side!r}: contact frames on several joints {joints}")
        out.append(FootPoints(joints.pop(), tuple(int(f) for f in ids)))
    return out


def ground_points(shapes: tuple[Shape, ...], feet: set[int]) -> list[GroundPoints]:
    """The shapes' lower-bound points grouped by joint (in joint order); every foot joint
    of ``feet`` among them, without points if it has no shape (its contact points hang
    from it)."""
    out = []
    for joint in sorted({s.joint_id for s in shapes} | feet):
        own = [shape_levers(s) for s in shapes if s.joint_id == joint]
        if not own:
            out.append(GroundPoints(joint, np.zeros((0, 3)), np.zeros(0), 0.0))
            continue
        levers, drops = zip(*own, strict=True)
        lever, drop = np.concatenate(levers), np.concatenate(drops)
        reach = float(np.max(np.linalg.norm(lever, axis=1) + drop))
        out.append(GroundPoints(joint, lever, drop, reach))
    return out


_POSV = get_lapack_funcs("posv", (np.eye(2),))
#: (hinges, cones) on a limit: ``mmik.limits.past_limits``'s pair.
_AtLimits = tuple[np.ndarray, np.ndarray]


def hand_frame_ids(model: pin.Model) -> tuple[int, int] | None:
    """Frame ids of the (left, right) hand: the first frame on each side whose name
    matches ``HAND_NAME``; None when the model has not both."""
    sides: dict[str, int] = {}
    for fid, frame in enumerate(model.frames):
        name = frame.name.lower()
        if not HAND_NAME.search(name):
            continue
        side = "left" if "left" in name or name.startswith("l") else None
        side = "right" if "right" in name or name.startswith("r") else side
        if side is not None:
            sides.setdefault(side, fid)
    return (sides["left"], sides["right"]) if len(sides) == 2 else None


def _solve_spd(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``matrix^-1 rhs`` for a symmetric positive definite ``matrix`` (LAPACK posv, a
    third of ``np.linalg.solve``'s overhead at this size); LU if it is not."""
    _, out, info = _POSV(matrix, rhs)
    return out if info == 0 else np.linalg.solve(matrix, rhs)


def posture_coordinates(model: pin.Model) -> np.ndarray:
    """Tangent indices of the pelvis orientation (root 3:6) and the spine joints' (by name)."""
    idx = [3, 4, 5]
    for j in range(2, model.njoints):
        if SPINE_NAME.search(model.names[j]):
            joint = model.joints[j]
            idx.extend(range(joint.idx_v, joint.idx_v + joint.nv))
    return np.array(idx, dtype=int)


class MMIKSolver:
    """Solves eq. 9 frame by frame for one character (state: pinocchio ``Data``, buffers).

    Args:
        character: the full-body character; its feet's contact frames are the C^jk.
        limits: joint limits (``mmik.limits.limits_from_clip``).
        ground: the terrain's height (the ground term); None for z = 0.
        weights: eq. 9 weights.
        params: iteration settings.
    """

    def __init__(
        self,
        character: Character,
        limits: JointLimits,
        ground: GroundFn | None = None,
        weights: MMIKWeights | None = None,
        params: SolverParams | None = None,
    ) -> None:
        self.model = character.model
        self.data = self.model.createData()
        self.limits = limits
        self.weights = weights or MMIKWeights()
        self.params = params or SolverParams()
        self.ground = ground or flat_ground
        self._feet = foot_points(character)
        feet = {f.joint_id for f in self._feet}
        self._bodies = ground_points(body_shapes(character), feet)
        self._is_foot = np.array([b.joint_id in feet for b in self._bodies])
        self._reach_m = np.array([b.reach_m for b in self._bodies])
        self._support = support_mask(self.model)
        # the contact points C^jk as levers on their foot's joint (frame placements)
        contacts = [(f.joint_id, i, fid) for i, f in enumerate(self._feet) for fid in f.contact_ids]
        self._contact_joint = np.array([j for j, _, _ in contacts], dtype=int)
        self._contact_foot = np.array([i for _, i, _ in contacts], dtype=int)
        self._contact_lever_m = np.array(
            [self.model.frames[fid].placement.translation for _, _, fid in contacts]
        ).reshape(-1, 3)
        self._near = self._near_ground(self._bodies)  # the bodies of this frame's ground term
        self._near_sets: dict[bytes, _NearGround] = {}
        n_points = len(contacts)
        n_points += sum(len(b.lever_m) for b in self._bodies)
        self._hands = hand_frame_ids(self.model)
        #: Frames a push can be applied at: every frame but the universe.
        self.push_candidates = list(range(1, len(self.model.frames)))
        nv = self.model.nv
        self._zero_v = np.zeros(nv)
        self._posture = posture_coordinates(self.model)
        w = self.weights
        self._sqrt_w = [
            np.sqrt(w.momentum_pose),
            np.sqrt(np.repeat([w.centroidal_velocity, w.centroidal_angular_velocity], 3)),
            *np.sqrt([w.velocity, w.push]),
        ]
        self._sqrt_stance = float(np.sqrt(w.stance))
        sqrt_ground = float(np.sqrt(w.ground))  # (slope, slope added past slack, slack)
        self._ground_slopes = (
            sqrt_ground,
            float(np.sqrt(w.ground_deep)) - sqrt_ground,
            w.ground_slack_m,
        )
        pose_w = np.full(nv, w.pose)
        pose_w[self._posture] += w.posture
        self._pose_w = pose_w
        self._sqrt_hands = float(np.sqrt(w.hands))
        rows = 3 * n_points + 6 + 6 + 1 + 6
        self._r, self._jac = np.empty(rows), np.empty((rows, nv))
        self._mapping = np.zeros((6, nv))
        self._pose_map = self._vel_map = self._mapping
        self._diag = np.diag_indices(nv)
        lower, _ = self.limits.hinge_bounds_rad
        self._hinge_out_sign = np.where(lower == 0.0, 1.0, -1.0)  # +1: the limit is below

    def nearest_frame(self, q: np.ndarray, point_m: np.ndarray) -> int:
        """Id of the frame of pose ``q`` nearest ``point_m`` (3,) (the pushed point)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        dist = [
            np.linalg.norm(self.data.oMf[f].translation - point_m) for f in self.push_candidates
        ]
        return self.push_candidates[int(np.argmin(dist))]

    def _linearise(
        self, x: np.ndarray, tg: FrameTargets, x_prev: np.ndarray | None, dt_s: float
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """E at ``x``, its gradient (nv,) and the Gauss-Newton normal matrix (nv, nv).

        The contact, momentum, ground and push residuals are stacked with their Jacobian;
        the two regularisers (one weight per coordinate) enter the gradient exactly
        (through ``dDifference``) but the normal matrix as their weights on the
        diagonal: their difference Jacobians are the identity up to the deviation's
        size, and a normal matrix only sets how fast the iteration goes, not where it ends.
        """
        model, data = self.model, self.data
        mapping = self._mapping  # I_f^-1 J_m at the frame's starting pose
        pose_map, vel_map = self._pose_map, self._vel_map  # weighted copies of it
        pin.computeJointJacobians(model, data, x)
        r, jac = self._r, self._jac
        _, sm, _, sp = self._sqrt_w
        # one 4 x 4 per body of the ground term (the feet among them), read once: the
        # contact and ground points are levers on them, their Jacobians one product
        near = self._near
        poses = np.array([data.oMi[j].homogeneous for j in near.joint_ids])
        points = np.einsum("pij,pj->pi", poses[near.body], near.lever_h)  # (C + P, 4)
        jac_map = point_map(data.J)
        row = self._contact_rows(tg, points[: near.n_contacts], jac_map)
        row = self._ground_rows(row, points[near.n_contacts :], jac_map)
        row = self._hand_rows(tg, row)
        dev = pin.difference(model, tg.pose, x)  # x - x_bar
        d_dev = pin.dDifference(model, tg.pose, x, pin.ARG1)
        blocks = [(pose_map @ dev, pose_map @ d_dev)]
        pose_res = self._pose_w * dev  # pose regulariser and posture prior
        cost = float(pose_res @ dev)
        grad = d_dev.T @ pose_res
        diag = self._pose_w
        if x_prev is not None:
            x_dot = pin.difference(model, x_prev, x) / dt_s
            d_step = pin.dDifference(model, x_prev, x, pin.ARG1)  # d_dot = d_step / dt
            blocks.append((vel_map @ x_dot - sm * tg.centroidal_vel, (vel_map / dt_s) @ d_step))
            vel_err = x_dot - tg.pose_vel
            cost += self.weights.velocity * float(vel_err @ vel_err)
            grad += (self.weights.velocity / dt_s) * (d_step.T @ vel_err)
            diag = diag + self.weights.velocity / dt_s**2
            if tg.push_frame is not None:
                magnitude = float(np.linalg.norm(tg.push_force_n))
                direction = tg.push_force_n / max(magnitude, 1e-12)
                jac_p = pin.getFrameJacobian(model, data, tg.push_frame, _LWA)[:3]
                relative = direction @ (jac_p - mapping[:3])  # pushed point ahead of the COM
                shortfall = self.params.push_speed_mps_per_n * magnitude - relative @ x_dot
                if magnitude > 0.0 and shortfall > 0.0:  # the one-sided norm
                    row_p = (-sp / dt_s) * (relative @ d_step)
                    blocks.append((np.array([sp * shortfall]), row_p[None]))
        for res, j in blocks:
            r[row : row + len(res)] = res
            jac[row : row + len(res)] = j
            row += len(res)
        rs, js = r[:row], jac[:row]
        hess = js.T @ js
        hess[self._diag] += diag
        return cost + float(rs @ rs), grad + js.T @ rs, hess

    def _contact_rows(self, tg: FrameTargets, points: np.ndarray, jac_map: np.ndarray) -> int:
        """Stack the contact term's residuals and Jacobian rows from row 0, the contact
        points at ``points`` (C, 4) (world, homogeneous) and ``jac_map`` (``point_map``);
        returns the next row."""
        if tg.stance is None:  # every foot weighs as in swing
            weight = np.ones(len(points))
        else:
            weight = np.where(tg.stance[self._contact_foot], self._sqrt_stance, 1.0)
        n, nv = 3 * len(points), self.model.nv
        target = tg.contact_points_m.reshape(-1, 3)
        self._r[:n] = (weight[:, None] * (points[:, :3] - target)).ravel()
        scale = weight[:, None] * self._near.support[: len(points)]  # (C, nv)
        rows = (points @ jac_map).reshape(-1, 3, nv) * scale[:, None]
        self._jac[:n] = rows.reshape(n, nv)
        return n

    def _ground_rows(self, row: int, points: np.ndarray, jac_map: np.ndarray) -> int:
        """Stack the ground term's one-sided residuals and Jacobian rows from ``row``, the
        near bodies' ground points at ``points`` (P, 4) (world, homogeneous) and
        ``jac_map`` (``point_map``); returns the next row."""
        r, jac, near, nv = self._r, self._jac, self._near, self.model.nv
        depth = self.ground(points[:, :2]) - (points[:, 2] - near.drop_m)
        below = depth > -SOLE_MARGIN_M
        if not below.any():
            return row
        d = depth[below]
        m = len(d)
        sh, deep, slack = self._ground_slopes
        r[row : row + m] = sh * np.maximum(d, 0.0) + deep * np.maximum(d - slack, 0.0)
        slope = sh + deep * (d > slack)  # d r / d depth
        support = near.support[near.n_contacts :][below]
        z_rows = points[below] @ jac_map[:, 2 * nv :]  # row z of each point's Jacobian
        jac[row : row + m] = (-slope[:, None] * support) * z_rows
        return row + m

    def _select_near_ground(self) -> None:
        """The bodies of this frame's ground term: the feet, and those whose shapes can
        come within ``GROUND_ACTIVE_M`` of the terrain at the pose of ``data``'s forward
        kinematics."""
        placements = self.data.oMi
        origins = np.array([placements[b.joint_id].homogeneous for b in self._bodies])[:, :3, 3]
        clearance = origins[:, 2] - self._reach_m - self.ground(origins[:, :2])
        near = self._is_foot | (clearance < GROUND_ACTIVE_M)
        key = near.tobytes()  # the same few sets of bodies frame after frame
        if key not in self._near_sets:
            chosen = [b for b, n in zip(self._bodies, near, strict=True) if n]
            self._near_sets[key] = self._near_ground(chosen)
        self._near = self._near_sets[key]

    def _near_ground(self, bodies: list[GroundPoints]) -> _NearGround:
        """``bodies`` (the feet among them) stacked for the ground and contact terms."""
        return _NearGround.of(bodies, self._support, self._contact_joint, self._contact_lever_m)

    def _hand_rows(self, tg: FrameTargets, row: int) -> int:
        """Stack the hand term's residuals and Jacobian rows from ``row`` (frame placements
        and joint Jacobians already computed); returns the next row."""
        if tg.hand_points_m is None or self._hands is None:
            return row
        weight = self._sqrt_hands
        for fid, target in zip(self._hands, tg.hand_points_m, strict=True):
            self._jac[row : row + 3] = (
                weight * pin.getFrameJacobian(self.model, self.data, fid, _LWA)[:3]
            )
            self._r[row : row + 3] = weight * (self.data.oMf[fid].translation - target)
            row += 3
        return row

    def _limited_step(
        self, x: np.ndarray, grad: np.ndarray, damped: np.ndarray, at_limits: _AtLimits
    ) -> tuple[np.ndarray, np.ndarray, _AtLimits]:
        """The damped step within the joint limits, the pose it leads to and that pose's
        joints on a limit (``x``'s are ``at_limits``: ``past_limits`` within
        ``LIMIT_SLACK_RAD``).

        Projected Newton: a hinge or spherical joint at its limit that the step would
        take further out is held fixed and the step solved again without it; a joint
        that only reaches its limit in this step is projected onto it.
        """
        limits, model = self.limits, self.model
        at_hinge, at_cone = at_limits
        free = np.ones(model.nv, dtype=bool)
        # a joint on its limit that the gradient pushes out is held from the start: a
        # hinge by the gradient's sign, a spherical joint by its gradient against the
        # direction away from the cone's axis (the log of its rotation from the mean)
        if at_hinge.any():
            pushed_out = self._hinge_out_sign * grad[limits.hinge_idx_v] > 0.0
            free[limits.hinge_idx_v[at_hinge & pushed_out]] = False
        for c in np.flatnonzero(at_cone) if at_cone.any() else ():
            cone = limits.cones[c]
            rot = pin.Quaternion(x[cone.idx_q : cone.idx_q + 4]).toRotationMatrix()
            away = pin.log3(cone.mean_rot.T @ rot)
            if grad[cone.idx_v : cone.idx_v + 3] @ away < 0.0:  # descent goes further out
                free[cone.idx_v : cone.idx_v + 3] = False
        step = self._free_step(damped, grad, free)
        raw = pin.integrate(model, x, step)
        near_hinge, near_cone = past_limits(limits, raw, LIMIT_SLACK_RAD)
        if not (near_hinge.any() or near_cone.any()):
            return step, raw, (near_hinge, near_cone)  # the usual case: clear of every limit
        for _ in range(3):  # a held joint changes the others' step; a few passes at most
            past_hinge, past_cone = past_limits(limits, raw)
            if not (past_hinge.any() or past_cone.any()):
                break  # within every limit
            out_hinge = at_hinge & past_hinge & free[limits.hinge_idx_v]
            out_cone = at_cone & past_cone & free[limits.cone_idx_v[:, 0]]
            if not (out_hinge.any() or out_cone.any()):
                raw = project(limits, raw)
                break
            free[limits.hinge_idx_v[out_hinge]] = False
            free[limits.cone_idx_v[out_cone].ravel()] = False
            step = self._free_step(damped, grad, free)
            raw = pin.integrate(model, x, step)
        else:
            raw = project(limits, raw)
        return step, raw, past_limits(limits, raw, LIMIT_SLACK_RAD)

    @staticmethod
    def _free_step(damped: np.ndarray, grad: np.ndarray, free: np.ndarray) -> np.ndarray:
        """The damped Newton step on the ``free`` coordinates (the others held at 0)."""
        if free.all():
            return -_solve_spd(damped, grad)
        step = np.zeros(len(grad))
        step[free] = -_solve_spd(damped[np.ix_(free, free)], grad[free])
        return step

    def solve(
        self,
        x_init: np.ndarray,
        tg: FrameTargets,
        x_prev: np.ndarray | None,
        dt_s: float,
    ) -> tuple[np.ndarray, int, bool]:
        """Minimise eq. 9 for one frame within the joint limits.

        Args:
            x_init: (nq,) starting pose (the previous solution moved with x_bar, or x_bar).
            tg: the frame's targets.
            x_prev: (nq,) previous frame's pose, or None (velocity and push terms off).
            dt_s: frame time.

        Returns:
            The pose (nq,), the iterations taken and whether the frame converged.
        """
        p = self.params
        x = project(self.limits, x_init)
        self._mapping = centroidal_map(self.model, self.data, x, self._zero_v)  # and FK at x
        self._select_near_ground()
        self._pose_map = self._sqrt_w[0] * self._mapping
        self._vel_map = self._sqrt_w[1][:, None] * self._mapping
        cost, grad, hess = self._linearise(x, tg, x_prev, dt_s)
        at_limits = past_limits(self.limits, x, LIMIT_SLACK_RAD)
        lam, growth = p.damping, 2.0
        for iteration in range(1, p.max_iterations + 1):
            damped = hess.copy()
            damped[self._diag] += lam * (hess[self._diag] + 1e-9)
            step, trial, trial_at_limits = self._limited_step(x, grad, damped, at_limits)
            predicted = -(2.0 * grad @ step + step @ hess @ step)  # the model's decrease of E
            if predicted < p.cost_tolerance * cost or np.abs(step).max() < p.step_tolerance:
                return x, iteration, True  # the model promises too little to go on
            trial_cost, trial_grad, trial_hess = self._linearise(trial, tg, x_prev, dt_s)
            if trial_cost < cost:
                gain = (cost - trial_cost) / predicted
                x, cost, grad, hess = trial, trial_cost, trial_grad, trial_hess
                at_limits = trial_at_limits
                # Nielsen's update: damping follows how well the model predicted the step
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * min(gain, 1.0) - 1.0) ** 3)
                lam, growth = max(lam, 1e-9), 2.0
            else:
                lam, growth = lam * growth, 2.0 * growth
        return x, p.max_iterations, False
