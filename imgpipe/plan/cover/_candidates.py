"""Stage 3 of the cover method: candidate views (seeds along their neighbourhood's normal, tilted views at edges and
misses, views aimed at what a lattice misses), and which of them the scene and the robot admit."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from imgpipe.plan.banned import BannedViews
from imgpipe.plan.coverage import Scene, footprint_support
from imgpipe.geometry.camera import CameraModel
from imgpipe.plan.reach import ReachConfig, camera_frames, check_reach, part_pose_matrix
from imgpipe.robot.kinematics import as_matrix, ik
from imgpipe.plan.sample import Samples, greedy_independent
from imgpipe.plan.cover._params import CoverParams


class _Admit:
    """Which candidate views may be used: the scene allows the camera there (not below the table,
    not in a fixture) and, with a robot cell (``reach``), the UR5e reaches the view at some roll
    without collision (:func:`reach.check_reach`, the same check the plan's views get afterwards).
    Dropping unreachable candidates before selection keeps the chosen set complete: trimming
    redundancy away (ILP, neighbourhood search) cannot leave a hole that only an unreachable view
    covered. ``banned`` (:class:`imgpipe.plan.banned.BannedViews`): views a rehearsal predicted to
    fail, refused like the scene's. ``support``: (samples, camera, tree, min share, min spread mm): views whose
    footprint holds less textured surface, or spread narrower (:func:`imgpipe.plan.coverage.footprint_support`),
    are refused too, as thin-edge views that would not register. Counts what it refuses."""

    def __init__(self, scene: Scene, reach: ReachConfig | None, part_points_mm: np.ndarray, banned: BannedViews | None = None,
                 support: tuple | None = None):
        self.scene, self.reach, self.part_points = scene, reach, part_points_mm
        self.banned = banned if banned is not None and len(banned) else None
        self.support = support
        self.rejected = 0  # by the scene (table, fixtures)
        self.unreachable = 0  # by the robot cell
        self.n_banned = 0
        self.thin = 0  # by the support check

    @property
    def active(self) -> bool:
        """Refuses more than the scene's and the robot's: banned views or thin-edge views."""
        return self.banned is not None or self.support is not None

    def mask(self, p: np.ndarray, d: np.ndarray) -> np.ndarray:
        ok = np.array([r is None for r in self.scene.view_rejections(p)], bool)
        self.rejected += int((~ok).sum())
        if self.support is not None and ok.any():
            samples, camera, tree, bar, bar_mm = self.support
            k = np.flatnonzero(ok)
            share, minor = footprint_support(samples, p[k], d[k], camera, tree=tree)
            thin = k[(share < bar) | (minor < bar_mm)]
            ok[thin] = False
            self.thin += len(thin)
        if self.banned is not None and ok.any():
            b = ok & self.banned.mask(p, d)
            ok &= ~b
            self.n_banned += int(b.sum())
        if self.reach is not None and ok.any():
            # A camera centre below the table plus the camera capsule's radius collides at every
            # roll and IK branch (the TCP is the camera): no IK needed for those.
            cfg = self.reach
            T = part_pose_matrix(cfg.part_position_mm, cfg.part_rotvec_rad)
            zb = (np.asarray(p, float) / 1000.0) @ T[2, :3] + T[2, 3]
            low = ok & (zb < cfg.table_z_m + cfg.camera_radius_m)
            ok &= ~low
            self.unreachable += int(low.sum())
            tool = as_matrix(np.asarray(cfg.tool, float))
            if np.allclose(tool[:3, 2], (0.0, 0.0, 1.0)) and np.allclose(tool[:2, 3], 0.0):
                # With the camera on tool0's axis the flange position and axis do not depend on the roll,
                # nor does the existence of an IK solution (joint limits aside): one solve at roll 0
                # rules out what is out of reach at every roll (check_reach would try 12 rolls, twice).
                free = np.array([[-1e9, 1e9]] * 6)
                q0 = np.asarray(cfg.q_home, float)
                for i in np.flatnonzero(ok):
                    Tbc = T @ camera_frames(p[i : i + 1], d[i : i + 1], np.zeros(1))[0]
                    if not len(ik(Tbc, tool=tool, q_near=q0, limits=free)):
                        ok[i] = False
                        self.unreachable += 1
            k = np.flatnonzero(ok)
            # Rolls every 90 deg instead of every 30: a candidate refused here that a finer roll would
            # rescue is only a candidate lost (what is admitted is reachable), and the refused ones,
            # most of them, cost 3x less.
            rolls = tuple(r for r in cfg.rolls_rad if abs(math.remainder(r, math.pi / 2)) < 1e-9)
            coarse = replace(cfg, rolls_rad=rolls or cfg.rolls_rad)
            rr = check_reach(p[k], d[k], coarse, part_points_mm=self.part_points)
            bad = k[~np.array([r.reachable for r in rr], bool)]
            ok[bad] = False
            self.unreachable += len(bad)
        return ok

    def __call__(self, p, d, s):
        ok = self.mask(p, d)
        return p[ok], d[ok], s[ok]


def _perp_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to each row of d (deterministic)."""
    ref = np.where(np.abs(d[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    u = np.cross(d, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(d, u)
    return u, w


def _tilted(points: np.ndarray, normals: np.ndarray, tilts_deg, n_az: int, standoff: float):
    """Views aimed at each point at depth ``standoff``, axis tilted away from -normal."""
    u, w = _perp_basis(normals)
    pos, dirs, src = [], [], []
    for t in tilts_deg:
        ct, st = math.cos(math.radians(t)), math.sin(math.radians(t))
        for k in range(n_az):
            a = 2 * math.pi * k / n_az
            back = ct * normals + st * (math.cos(a) * u + math.sin(a) * w)  # from the surface toward the camera
            pos.append(points + standoff * back)
            dirs.append(-back)
            src.append(np.arange(len(points)))
    return np.vstack(pos), np.vstack(dirs), np.concatenate(src)


def candidates(samples: Samples, camera: CameraModel, params: CoverParams, *, seed: int, tree: cKDTree):
    """Seed-based candidate views: (positions, directions, seed sample index, is-edge flag per seed)."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(samples))
    R = camera.usable_radius_mm
    seeds = order[greedy_independent(samples.points[order], params.seed_spacing * R, samples.normals[order])]
    seeds.sort()
    # Mean normal of each seed's neighbourhood (same side only: thin parts have two).
    st = cKDTree(samples.points[seeds])
    pairs = st.sparse_distance_matrix(tree, R, output_type="ndarray")
    si, nj = pairs["i"], pairs["j"]
    dots = np.einsum("ij,ij->i", samples.normals[nj], samples.normals[seeds][si])
    same = dots > 0.5
    v = np.stack([np.bincount(si[same], samples.normals[nj[same], j], minlength=len(seeds)) for j in range(3)], axis=1)
    nbar = v / np.linalg.norm(v, axis=1, keepdims=True)
    cos_edge = math.cos(math.radians(params.edge_angle_deg))
    edge = np.zeros(len(seeds), bool)
    edge[si[same & (dots < cos_edge)]] = True
    pos = samples.points[seeds] + camera.focus_mm * nbar
    dirs = -nbar
    src = seeds.copy()
    if edge.any():
        e = seeds[edge]
        # Own normal as well as the mean: at an edge they differ.
        own = samples.normals[e]
        tp, td, ts = _tilted(samples.points[e], own, params.tilts_deg, params.n_azimuth, camera.focus_mm)
        pos = np.vstack([pos, samples.points[e] + camera.focus_mm * own, tp])
        dirs = np.vstack([dirs, -own, td])
        src = np.concatenate([src, e, e[ts]])
    return pos, dirs, src


def _targeted(samples: Samples, camera: CameraModel, miss: np.ndarray, tree: cKDTree, params: CoverParams):
    """Candidates aimed at clumps of uncovered samples (their centroid and mean normal), plus tilts."""
    R = camera.usable_radius_mm
    sel = miss[greedy_independent(samples.points[miss], 0.3 * R, samples.normals[miss])]
    is_miss = np.zeros(len(samples), bool)
    is_miss[miss] = True
    # Each clump: the missed samples within 0.8 R of its seed whose normals are within ~45 deg.
    pairs = cKDTree(samples.points[sel]).sparse_distance_matrix(tree, 0.8 * R, output_type="ndarray")
    i, j = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    ok = is_miss[j] & (np.einsum("ij,ij->i", samples.normals[j], samples.normals[sel[i]]) > 0.7)
    i, j = i[ok], j[ok]
    cnt = np.bincount(i, minlength=len(sel))
    cen = np.stack([np.bincount(i, samples.points[j, c], minlength=len(sel)) for c in range(3)], axis=1) / cnt[:, None]
    v = np.stack([np.bincount(i, samples.normals[j, c], minlength=len(sel)) for c in range(3)], axis=1)
    nrm = v / np.linalg.norm(v, axis=1, keepdims=True)
    tp, td, ts = _tilted(cen, nrm, (0.0, params.tilts_deg[0]), params.n_azimuth // 2, camera.focus_mm)
    pos = np.vstack([cen + camera.focus_mm * nrm, tp])
    dirs = np.vstack([-nrm, td])
    return pos, dirs, np.concatenate([sel, sel[ts]])
