"""Geometry metrics as DESIGN.md defines them, plus the run-success helpers.

CD x 1e3 = 1000 * (mean d^2(pred -> gt) + mean d^2(gt -> pred)), d in metres, between
area-uniform point samples (default 100k per mesh). F-score: precision / recall = percentage of
points with d^2 <= 1e-3 (d <= 3.16 cm), F = 2PR/(P+R), in percent.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

FSCORE_D2_THRESHOLD = 1.0e-3
DEFAULT_SAMPLES = 100_000


def sample_surface(vertices, faces, n: int = DEFAULT_SAMPLES, seed: int | np.random.Generator = 0) -> np.ndarray:
    """n points uniform by area on a triangle mesh (triangle chosen by area, then uniform barycentric)."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError("mesh has no area to sample")
    idx = rng.choice(f.shape[0], size=n, p=area / total)
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    a, b, c = tri[idx, 0], tri[idx, 1], tri[idx, 2]
    return (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c


def _sq_dists(src: np.ndarray, dst, workers: int = 1) -> np.ndarray:
    tree = dst if isinstance(dst, cKDTree) else cKDTree(dst)
    d, _ = tree.query(src, k=1, workers=workers)
    return d * d


def chamfer_fscore(pred_vertices, pred_faces, gt_vertices, gt_faces, n_samples: int = DEFAULT_SAMPLES, seed: int = 0, threshold_d2: float = FSCORE_D2_THRESHOLD) -> dict:
    """{'cd_x1e3', 'fscore', 'precision', 'recall'} between two meshes (seeded sampling)."""
    rng = np.random.default_rng(seed)
    p = sample_surface(pred_vertices, pred_faces, n_samples, rng)
    g = sample_surface(gt_vertices, gt_faces, n_samples, rng)
    return chamfer_fscore_points(p, g, threshold_d2)


def chamfer_fscore_points(pred_points, gt_points, threshold_d2: float = FSCORE_D2_THRESHOLD, workers: int = 1,
                          gt_tree: cKDTree | None = None) -> dict:
    d_pg = _sq_dists(np.asarray(pred_points), gt_tree if gt_tree is not None else np.asarray(gt_points), workers)
    d_gp = _sq_dists(np.asarray(gt_points), np.asarray(pred_points), workers)
    precision = 100.0 * float(np.mean(d_pg <= threshold_d2))
    recall = 100.0 * float(np.mean(d_gp <= threshold_d2))
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return {"cd_x1e3": 1000.0 * float(d_pg.mean() + d_gp.mean()), "fscore": f, "precision": precision, "recall": recall}


def chamfer_x1e3(pred_vertices, pred_faces, gt_vertices, gt_faces, n_samples: int = DEFAULT_SAMPLES, seed: int = 0) -> float:
    return chamfer_fscore(pred_vertices, pred_faces, gt_vertices, gt_faces, n_samples, seed)["cd_x1e3"]


def fscore(pred_vertices, pred_faces, gt_vertices, gt_faces, n_samples: int = DEFAULT_SAMPLES, seed: int = 0) -> float:
    return chamfer_fscore(pred_vertices, pred_faces, gt_vertices, gt_faces, n_samples, seed)["fscore"]


class SequenceScorer:
    """CD x 1e3 and F-score of predicted (N, V, 3) sequences against one truth sequence.

    The truth's samples and KD-trees are made once and kept for every prediction scored (an
    oracle sweep scores a dozen against the same truth), and queries use every core. Frame i
    samples the truth from seed (seed, i, 1) and a prediction from (seed, i, 0), so a
    prediction's score does not depend on what was scored before it.
    """

    # truth samples kept at most (points over all frames): 100 frames of 100k samples, ~0.5 GB
    # with their trees; longer sequences are sampled again for each prediction
    MAX_KEPT_POINTS = 10_000_000

    def __init__(self, gt_frames, gt_faces, n_samples: int = DEFAULT_SAMPLES, seed: int = 0, workers: int = -1):
        self.gt_frames, self.gt_faces = gt_frames, gt_faces
        self.n, self.seed, self.workers = int(n_samples), int(seed), workers
        self._kept = {} if len(gt_frames) * self.n <= self.MAX_KEPT_POINTS else None

    def _truth(self, i: int):
        if self._kept is not None and i in self._kept:
            return self._kept[i]
        points = sample_surface(self.gt_frames[i], self.gt_faces, self.n, np.random.default_rng((self.seed, i, 1)))
        truth = (points, cKDTree(points))
        if self._kept is not None:
            self._kept[i] = truth
        return truth

    def __call__(self, pred_frames, faces) -> dict:
        if len(pred_frames) != len(self.gt_frames):
            raise ValueError(f"{len(pred_frames)} predicted frames against {len(self.gt_frames)} of truth")
        per = []
        for i, pred in enumerate(pred_frames):
            points, tree = self._truth(i)
            p = sample_surface(pred, faces, self.n, np.random.default_rng((self.seed, i, 0)))
            per.append(chamfer_fscore_points(p, points, workers=self.workers, gt_tree=tree))
        cd = [m["cd_x1e3"] for m in per]
        fs = [m["fscore"] for m in per]
        return {"cd_x1e3": float(np.mean(cd)), "fscore": float(np.mean(fs)), "per_frame_cd_x1e3": cd, "per_frame_fscore": fs}


def sequence_metrics(pred_frames, gt_frames, faces, gt_faces=None, n_samples: int = DEFAULT_SAMPLES, seed: int = 0) -> dict:
    """Per-frame and mean CD x 1e3 / F-score over (N, V, 3) sequences (SequenceScorer, once)."""
    return SequenceScorer(gt_frames, faces if gt_faces is None else gt_faces, n_samples, seed)(pred_frames, faces)


# --------------------------------------------------------------------------- edge strain


def free_edges(faces, attached_ids=()) -> np.ndarray:
    """(E, 2) unique edges of a triangle mesh, less those with both ends attached (the body
    stretches those, not the cloth)."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    e = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    attached = np.zeros(int(f.max()) + 1 if f.size else 0, dtype=bool)
    attached[np.asarray(attached_ids, dtype=np.int64)] = True
    return e[~(attached[e[:, 0]] & attached[e[:, 1]])] if e.size else e


def edge_strain(frames, rest_vertices, edges) -> dict:
    """Per frame p99 and max of |e| / |e_rest| - 1 over ``edges`` (rest edges under 1e-9 m
    ignored); 'p99' and 'max' are lists, one value a frame."""
    x = np.asarray(frames, dtype=np.float64)
    r = np.asarray(rest_vertices, dtype=np.float64)
    rest = np.linalg.norm(r[edges[:, 0]] - r[edges[:, 1]], axis=1)
    keep = rest > 1e-9
    if not keep.any():
        return {"p99": [0.0] * len(x), "max": [0.0] * len(x)}
    e = edges[keep]
    cur = np.linalg.norm(x[:, e[:, 0]] - x[:, e[:, 1]], axis=2)
    s = cur / rest[keep] - 1.0
    return {"p99": np.percentile(s, 99, axis=1).tolist(), "max": s.max(axis=1).tolist()}


# --------------------------------------------------------------------------- success helpers


def max_edge_stretch(rest_vertices, vertices, faces) -> float:
    """Largest current/rest edge length ratio (rest edges shorter than 1e-9 m ignored)."""
    e = free_edges(faces)
    r = np.asarray(rest_vertices, dtype=np.float64)
    x = np.asarray(vertices, dtype=np.float64)
    rl = np.linalg.norm(r[e[:, 0]] - r[e[:, 1]], axis=1)
    cl = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
    ok = rl > 1e-9
    return float(np.max(cl[ok] / rl[ok])) if ok.any() else 1.0


def run_succeeded(result, stretch_limit: float = 3.0) -> bool:
    """DESIGN.md: every frame finite, no vertex deeper than dx inside the body, no edge > 3x rest."""
    return bool(np.all(result.ok) and np.all(np.isfinite(result.positions)) and np.all(result.max_edge_stretch <= stretch_limit))


def success_rate(results) -> float:
    results = list(results)
    return 100.0 * sum(run_succeeded(r) for r in results) / max(len(results), 1)
