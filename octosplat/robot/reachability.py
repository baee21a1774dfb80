"""Reachable camera poses of the arm over a joint grid, cached on disk, and the nearest-pose search.

Forward kinematics over joints 1-5 (joint 6 only rolls the camera about its optical axis) give
a table of camera positions and viewing directions; a candidate viewpoint is projected onto its
nearest table pose (a KD-tree on position and weighted direction), then joint 6 is set to match
the candidate's image roll. Poses are in the arm base frame; nothing here looks at a map.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree

from octosplat.core.geometry import invert
from octosplat.core.native import cache_root
from octosplat.core.types import Viewpoint, check_rigid
from octosplat.io.atomic import write_npz
from octosplat.robot.model import NUM_JOINTS, ArmModel

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
_CHUNK = 200_000
_FIRST_PASS = 0.35  # share of the search bound tried first
_ROTATION_TOL = 1e-9


@dataclass
class Projection:
    """Candidates projected onto reachable poses (arm base frame, N candidates).

    Attributes:
        joints: [N, 6] float64 joint configuration in radians, within the URDF limits.
        T_arm_cam: [N, 4, 4] float64 camera pose ``FK(joints) @ T_flange_cam`` (OpenCV axes),
            computed from one FK at joint 6 = 0 and the exact joint-6 rotation.
        position_error: [N] metres between the candidate's camera centre and the projected one.
        angle_error: [N] radians between the two optical axes.
        table_index: [N] int64 row of the FK table the pose came from.
        ok: [N] bool, both errors within the config's tolerances.
    """

    joints: np.ndarray
    T_arm_cam: np.ndarray
    position_error: np.ndarray
    angle_error: np.ndarray
    table_index: np.ndarray
    ok: np.ndarray


def joint_grid(model: ArmModel) -> list[np.ndarray]:
    """Grid values (radians) of joints 1-5: a full-turn joint is sampled over one turn
    ``[-pi, pi)``, any other evenly from its lower to its upper limit."""
    grids = []
    for j, n in enumerate(model.config.grid):
        lo, hi = float(model.lower[j]), float(model.upper[j])
        if hi - lo >= 2 * np.pi - 1e-9:
            vals = np.linspace(-np.pi, np.pi, n, endpoint=False)
            vals = np.clip(vals, lo, hi)
        elif n == 1:
            vals = np.array([0.5 * (lo + hi)])
        else:
            vals = np.linspace(lo, hi, n)
        grids.append(vals)
    return grids


def cache_key(model: ArmModel) -> str:
    """Hex digest of everything the table's content depends on (URDF text, grid, camera, rule)."""
    cfg = model.config
    fields = {
        "version": FORMAT_VERSION,
        "urdf": hashlib.sha256(model.urdf.text.encode()).hexdigest(),
        "links": [cfg.base_link, cfg.flange_link],
        "grid": list(cfg.grid),
        "hand_eye": [list(cfg.hand_eye_xyz), list(cfg.hand_eye_rpy)],
        "rule": [cfg.min_height, cfg.column_radius, cfg.column_height, cfg.link_clearance],
    }
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()


def cache_path(model: ArmModel, folder: str | Path) -> Path:
    """Where the table of ``model`` is cached inside ``folder``."""
    return Path(folder) / f"{model.urdf.path.stem}_{cache_key(model)[:16]}.npz"


class ReachabilityTable:
    """Camera poses reachable on the joint grid, and the projection of candidates onto them.

    The table covers every configuration of the joint 1-5 grid. Joint 1 moves the rest of the
    arm rigidly (:meth:`ArmModel.joint1_motion`), so it is stored factorised: the poses of the
    joint 2-5 grid at joint 1 = 0 and, per joint-1 value, the rigid motion ``A`` and which of
    those poses pass the self-collision rule. Row ``r`` of the table is configuration
    ``(r // R, r % R)`` of (joint 1 value, joint 2-5 configuration), ``R`` = joint 2-5 grid size.

    Attributes:
        model: the arm.
        grids: joint 1-5 grid values, radians.
        rest_position: [R, 3] float32 point of the joint-6 axis nearest the camera centre (the
            centre itself for a camera on the axis), at joint 1 = 0 (arm base frame, metres).
        rest_direction: [R, 3] float32 unit optical axis at joint 1 = 0.
        valid: [n1, R] bool, the pose of (joint 1 value, joint 2-5 configuration) passes the
            self-collision rule.
        motion: [n1, 4, 4] float64 joint-1 motions ``A``.
        key: the cache key the table was built for.
    """

    def __init__(
        self,
        model: ArmModel,
        grids: list[np.ndarray],
        rest_position: np.ndarray,
        rest_direction: np.ndarray,
        valid: np.ndarray,
        motion: np.ndarray,
        key: str,
    ) -> None:
        self.model = model
        self.grids = grids
        self.rest_position = rest_position
        self.rest_direction = rest_direction
        self.valid = valid
        self.motion = motion
        self.key = key
        self.shoulder = model.frame_poses(np.zeros(NUM_JOINTS))[model.frame_index["shoulder"], 0, :3, 3]
        w = model.config.direction_weight
        features = np.hstack([rest_position, w * rest_direction]).astype(np.float64)
        # One KD-tree per distinct validity mask (a single one for an arm symmetric about joint 1).
        self._trees: list[tuple[cKDTree | None, np.ndarray]] = []
        self._tree_of = np.zeros(len(valid), dtype=np.int64)
        masks: dict[bytes, int] = {}
        for i, mask in enumerate(valid):
            tag = np.packbits(mask).tobytes()
            if tag not in masks:
                rows = np.flatnonzero(mask)
                tree = (
                    cKDTree(features[rows], balanced_tree=False, compact_nodes=False) if len(rows) else None
                )
                masks[tag] = len(self._trees)
                self._trees.append((tree, rows))
            self._tree_of[i] = masks[tag]
        self._bound = self._search_bound()
        self._position_bound = self._search_position_bound()
        self._cells = [self._cell_grid(rest_position[rows]) for _, rows in self._trees]
        dist = np.linalg.norm(rest_position - self.shoulder, axis=1)
        self.reach = float(dist[valid.any(axis=0)].max()) if valid.any() else 0.0
        """Largest distance (metres) of a reachable camera centre from the shoulder (joint 2)."""

    def _search_bound(self) -> float:
        """Feature distance within which every pose meeting both tolerances lies."""
        cfg = self.model.config
        lateral = self.model.camera_axis_offset
        chord = 2.0 * np.sin(0.5 * np.deg2rad(cfg.max_angle_error_deg))
        return (
            1.01 * float(np.hypot(cfg.max_position_error + 2.0 * lateral, cfg.direction_weight * chord))
            + 1e-9
        )

    def _search_position_bound(self) -> float:
        """Distance of the table's axis point within which every pose meeting the position tolerance lies."""
        lateral = self.model.camera_axis_offset
        return 1.01 * (self.model.config.max_position_error + 2.0 * lateral) + 1e-9

    def _cell_grid(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
        """A coarse occupancy grid of ``positions`` [K, 3] grown by the position search bound: a
        query position outside it has no table pose within that bound (its KD-tree query is skipped)."""
        if len(positions) == 0:
            return None
        grow = 3
        cell = self._position_bound / grow
        lo = positions.min(axis=0).astype(np.float64) - (grow + 1) * cell
        idx = np.floor((positions - lo) / cell).astype(np.int64)
        occ = np.zeros(idx.max(axis=0) + grow + 2, dtype=bool)
        occ[tuple(idx.T)] = True
        # Cells within the bound of an occupied cell's points: offsets whose nearest corners are
        # closer than ``grow`` cells.
        r = np.arange(-grow, grow + 1)
        gap = np.maximum(np.abs(np.stack(np.meshgrid(r, r, r, indexing="ij"))) - 1, 0)
        ball = np.sum(gap**2, axis=0) <= grow**2
        occ = binary_dilation(occ, structure=ball)
        return occ, lo, cell

    def _may_reach(self, group: int, positions: np.ndarray) -> np.ndarray:
        """[N] bool: table poses of tree ``group`` may lie within the bound of ``positions`` [N, 3]."""
        grid = self._cells[group]
        if grid is None:
            return np.zeros(len(positions), dtype=bool)
        occ, lo, cell = grid
        idx = np.floor((positions - lo) / cell).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < occ.shape), axis=1)
        hit = np.zeros(len(positions), dtype=bool)
        hit[inside] = occ[tuple(idx[inside].T)]
        return hit

    def __len__(self) -> int:
        """Number of reachable poses (grid configurations passing the self-collision rule)."""
        return int(self.valid.sum())

    @property
    def evaluated(self) -> int:
        """Number of grid configurations the table covers (before the self-collision rule)."""
        return int(self.valid.size)

    # -- building and caching ----------------------------------------------------------------
    @classmethod
    def build(cls, model: ArmModel) -> ReachabilityTable:
        """Evaluate FK over the joint 2-5 grid, compose with every joint-1 value and apply the
        self-collision rule; where joint 1 turns about the base z axis the rule (symmetric about
        that axis) is evaluated once for all joint-1 values."""
        t0 = time.perf_counter()
        grids = joint_grid(model)
        rest = np.stack(np.meshgrid(*grids[1:], indexing="ij"), axis=-1).reshape(-1, 4)
        q = np.zeros((len(rest), NUM_JOINTS))
        q[:, 1:5] = rest
        valid0, pos, dirs = [], [], []
        for s in range(0, len(q), _CHUNK):
            frames = model.frame_poses_torch(q[s : s + _CHUNK])
            cam = frames[model.frame_index["flange"]] @ model.T_flange_cam.astype(np.float32)
            valid0.append(model.self_collision_free(frames))
            pos.append(model.axis_point(cam).astype(np.float32))
            dirs.append(cam[:, :3, 2])
        valid0 = np.concatenate(valid0)
        motion = model.joint1_motion(grids[0])
        symmetric = np.allclose(motion[:, :3, 3], 0.0, atol=_ROTATION_TOL) and np.allclose(
            motion[:, 2, :3], [0.0, 0.0, 1.0], atol=_ROTATION_TOL
        )
        valid = np.empty((len(grids[0]), len(rest)), dtype=bool)
        for i1, q1 in enumerate(grids[0]):
            if symmetric:
                valid[i1] = valid0
                continue
            qi = q.copy()
            qi[:, 0] = q1
            valid[i1] = np.concatenate(
                [
                    model.self_collision_free(model.frame_poses_torch(qi[s : s + _CHUNK]))
                    for s in range(0, len(qi), _CHUNK)
                ]
            )
        direction = np.concatenate(dirs).astype(np.float32)
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        table = cls(
            model, grids, np.concatenate(pos).astype(np.float32), direction, valid, motion, cache_key(model)
        )
        log.info(
            "FK table: %d of %d grid configurations reachable without self-collision (%.2f s)",
            len(table),
            table.evaluated,
            time.perf_counter() - t0,
        )
        return table

    def save(self, path: str | Path) -> Path:
        """Write the table to ``path`` (npz without pickled objects, written atomically)."""
        return write_npz(
            path,
            fsync=False,
            key=np.array(self.key),
            version=np.array(FORMAT_VERSION),
            rest_position=self.rest_position,
            rest_direction=self.rest_direction,
            valid=np.packbits(self.valid, axis=1),
            motion=self.motion,
            **{f"grid{j}": g for j, g in enumerate(self.grids)},
        )

    @classmethod
    def load(cls, model: ArmModel, path: str | Path) -> ReachabilityTable:
        """Read a table written by :meth:`save` for ``model``.

        Raises:
            ValueError: when the file belongs to another model, grid or format, or its arrays
                are inconsistent (callers rebuild then).
        """
        key = cache_key(model)
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key or int(z["version"]) != FORMAT_VERSION:
                raise ValueError(f"{path} was built for another arm, grid or format")
            grids = [np.asarray(z[f"grid{j}"], dtype=np.float64) for j in range(5)]
            position = np.asarray(z["rest_position"], dtype=np.float32)
            direction = np.asarray(z["rest_direction"], dtype=np.float32)
            packed = np.asarray(z["valid"], dtype=np.uint8)
            motion = np.asarray(z["motion"], dtype=np.float64)
        sizes = [len(g) for g in grids]
        n_rest = int(np.prod(sizes[1:]))
        if (
            sizes != list(model.config.grid)
            or position.shape != (n_rest, 3)
            or direction.shape != (n_rest, 3)
        ):
            raise ValueError(f"{path} has inconsistent array shapes")
        if motion.shape != (sizes[0], 4, 4) or packed.shape[0] != sizes[0]:
            raise ValueError(f"{path} has inconsistent joint-1 arrays")
        valid = np.unpackbits(packed, axis=1, count=n_rest).astype(bool)
        if not all(np.all(np.isfinite(a)) for a in (position, direction, motion)):
            raise ValueError(f"{path} has non-finite poses")
        return cls(model, grids, position, direction, valid, motion, key)

    @classmethod
    def load_or_build(cls, model: ArmModel, cache_dir: str | Path | None = None) -> ReachabilityTable:
        """The cached table for ``model`` (``robot.cache_dir``), built and cached when missing or stale."""
        folder = Path(cache_dir or model.config.cache_dir or cache_root() / "fk")
        path = cache_path(model, folder)
        if path.exists():
            try:
                return cls.load(model, path)
            except Exception as e:  # corrupt, truncated or foreign file: rebuild it
                log.warning("FK table cache %s unusable (%s); rebuilding", path, e)
        table = cls.build(model)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            table.save(path)
        except OSError as e:
            log.warning("could not cache the FK table at %s: %s", path, e)
        return table

    # -- queries -----------------------------------------------------------------------------
    def joints(self, rows: np.ndarray) -> np.ndarray:
        """[K, 6] joint configurations of table ``rows`` [K] (joint 6 = 0), radians."""
        sub = np.unravel_index(np.asarray(rows, dtype=np.int64), [len(g) for g in self.grids])
        q = np.zeros((len(sub[0]), NUM_JOINTS))
        for j in range(5):
            q[:, j] = self.grids[j][sub[j]]
        return q

    def poses(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stored camera axis point [K, 3] and optical axis [K, 3] (arm base frame) of table ``rows``."""
        rows = np.asarray(rows, dtype=np.int64)
        n_rest = self.rest_position.shape[0]
        i1, r = rows // n_rest, rows % n_rest
        R, t = self.motion[i1, :3, :3], self.motion[i1, :3, 3]
        pos = np.einsum("nij,nj->ni", R, self.rest_position[r].astype(np.float64)) + t
        return pos, np.einsum("nij,nj->ni", R, self.rest_direction[r].astype(np.float64))

    def _nearest(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Feature distances [N, n1 * k] and table rows [N, n1 * k] of the ``k`` nearest poses
        for every joint-1 value (inf / -1 where none lies within the search bound).

        Two passes: within ``_FIRST_PASS`` of the bound first (cheap, and where reachable
        candidates find their pose), then within the whole bound for candidates that found
        nothing. The nearest pose is the same either way; the joint-motion choice is made among
        the neighbours of the pass that found them.
        """
        n, n1, n_rest = len(query), len(self.motion), self.rest_position.shape[0]
        w = self.model.config.direction_weight
        dists = np.full((n, n1, k), np.inf)
        rows = np.full((n, n1, k), -1, dtype=np.int64)
        pairs = []  # (joint-1 index, candidate indices, local query features)
        for i1 in range(n1):
            group = int(self._tree_of[i1])
            if self._trees[group][0] is None:
                continue
            R, t = self.motion[i1, :3, :3], self.motion[i1, :3, 3]
            # The inverse joint-1 motion applied to the query is the motion applied to the table.
            p_loc = (query[:, :3] - t) @ R
            near = np.flatnonzero(self._may_reach(group, p_loc))
            if len(near):
                pairs.append((i1, near, np.hstack([p_loc[near], (query[near, 3:] / w) @ R * w])))
        found = np.zeros(n, dtype=bool)
        for bound in (_FIRST_PASS * self._bound, self._bound):
            for i1, near, q_loc in pairs:
                todo = ~found[near]
                if not todo.any():
                    continue
                tree, local = self._trees[self._tree_of[i1]]
                kk = min(k, len(local))
                d, j = tree.query(q_loc[todo], k=kk, distance_upper_bound=bound)
                d, j = d.reshape(-1, kk), j.reshape(-1, kk)
                hit = np.isfinite(d)
                idx = near[todo]
                dists[idx, i1, :kk] = d
                rows[idx, i1, :kk] = np.where(hit, i1 * n_rest + local[np.minimum(j, len(local) - 1)], -1)
            found |= np.isfinite(dists).any(axis=(1, 2))
        return dists.reshape(n, n1 * k), rows.reshape(n, n1 * k)

    def _joint6(self, T_joint6: np.ndarray, T_arm_cam: np.ndarray, current6: float) -> np.ndarray:
        """[N] joint-6 angles rolling the camera's x axis onto the candidates' (the image stays as
        sampled), the turn within the limits closest to the current joint 6."""
        q6 = self.model.roll_to_match(T_joint6, T_arm_cam[:, :3, 0])
        lo, hi = self.model.lower[5], self.model.upper[5]
        # Where the limits admit no equivalent turn, the nearest limit (the image is then rolled).
        turns = q6[:, None] + 2 * np.pi * np.arange(-3, 4)[None]
        inside = (turns >= lo) & (turns <= hi)
        cost = np.where(inside, np.abs(turns - current6), np.inf)
        pick = turns[np.arange(len(q6)), np.argmin(cost, axis=1)]
        return np.where(inside.any(axis=1), pick, np.clip(q6, lo, hi))

    def project(self, T_arm_cam: np.ndarray, current: np.ndarray | None = None) -> Projection:
        """Project candidate camera poses onto their nearest reachable poses.

        Args:
            T_arm_cam: [N, 4, 4] candidate camera poses in the arm base frame (OpenCV axes).
            current: [6] the arm's current joints (radians); among the ``neighbours`` nearest
                table poses per joint-1 value the one with the least weighted feature distance
                plus joint motion wins. None: the nearest.

        Returns:
            The :class:`Projection`; ``ok`` marks candidates within the position and angle
            tolerances of ``robot:``. Where no table pose lies within the tolerances' search
            radius the errors are inf and the joints are the zero configuration.
        """
        T_arm_cam = np.asarray(T_arm_cam, dtype=np.float64).reshape(-1, 4, 4)
        n = len(T_arm_cam)
        cfg = self.model.config
        w = cfg.direction_weight
        query = np.hstack([self.model.axis_point(T_arm_cam), w * T_arm_cam[:, :3, 2]])
        dist, rows = self._nearest(query, cfg.neighbours)
        found = np.isfinite(dist).any(axis=1) if n else np.zeros(0, bool)
        cost = dist.copy()
        if current is not None and cfg.joint_motion_weight > 0 and n:
            current = np.asarray(current, dtype=np.float64).reshape(NUM_JOINTS)
            hit = rows >= 0
            motion = np.zeros_like(dist)
            motion[hit] = np.linalg.norm(self.joints(rows[hit])[:, :5] - current[:5], axis=1)
            cost = cost + cfg.joint_motion_weight * motion
        best = np.argmin(cost, axis=1) if n else np.zeros(0, np.int64)
        chosen = np.where(found, rows[np.arange(n), best] if n else best, 0)
        q = self.joints(chosen)
        current6 = float(current[5]) if current is not None else 0.0
        T6 = self.model.frame_poses(q)[self.model.frame_index["joint6"]] if n else np.zeros((0, 4, 4))
        q[:, 5] = self._joint6(T6, T_arm_cam, current6) if n else 0.0
        q[~found] = 0.0
        T = self.model.roll_pose(T6, q[:, 5])
        if (~found).any():
            T[~found] = self.model.camera_pose(q[~found])
        pos_err = np.linalg.norm(T[:, :3, 3] - T_arm_cam[:, :3, 3], axis=1)
        cos = np.clip(np.einsum("ni,ni->n", T[:, :3, 2], T_arm_cam[:, :3, 2]), -1.0, 1.0)
        ang_err = np.arccos(cos)
        pos_err[~found], ang_err[~found] = np.inf, np.inf
        ok = (pos_err <= cfg.max_position_error) & (ang_err <= np.deg2rad(cfg.max_angle_error_deg))
        return Projection(q, T, pos_err, ang_err, chosen.astype(np.int64), ok)

    def project_viewpoints(
        self, viewpoints: Sequence[Viewpoint], T_world_base: np.ndarray, current: np.ndarray | None = None
    ) -> tuple[list[Viewpoint], Projection]:
        """World-frame candidates onto reachable poses for the mobile base at ``T_world_base``.

        Args:
            viewpoints: candidates (their ``T_world_cam`` is the wish).
            T_world_base: [4, 4] mobile-base pose the joints will refer to.
            current: [6] current joints, for the joint-motion tie-break.

        Returns:
            Copies of the candidates within tolerance, carrying the projected ``T_world_cam``
            (exact FK), ``joints`` and ``T_world_base``, and the projection of all candidates
            (for the errors of those dropped).
        """
        T_world_base = check_rigid(T_world_base, "T_world_base")
        T_world_arm = T_world_base @ self.model.T_base_arm
        wish = (
            np.stack([np.asarray(vp.T_world_cam, dtype=np.float64) for vp in viewpoints])
            if viewpoints
            else None
        )
        T_arm_cam = invert(T_world_arm)[None] @ wish if wish is not None else np.zeros((0, 4, 4))
        pr = self.project(T_arm_cam, current)
        out = [
            replace(
                vp,
                T_world_cam=T_world_arm @ pr.T_arm_cam[i],
                joints=pr.joints[i].copy(),
                T_world_base=T_world_base,
            )
            for i, vp in enumerate(viewpoints)
            if pr.ok[i]
        ]
        return out, pr

    def workspace_center(self, T_world_base: np.ndarray) -> np.ndarray:
        """[3] the shoulder (centre of the reachable ball of radius :attr:`reach`) in world coordinates."""
        T = np.asarray(T_world_base, dtype=np.float64) @ self.model.T_base_arm
        return T[:3, :3] @ self.shoulder + T[:3, 3]
