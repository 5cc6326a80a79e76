"""Meshing the implicit surface: sampling the field on a graded rectilinear grid, marching cubes, decimation,
an isotropic remesher toward a per-part edge length (edge split / collapse / flip, `_MeshEditor`),
tangential relaxation with projection back onto the surface, and cutting the mesh at the midplane and
joining it to its mirror image; closed-manifold and volume checks."""

from __future__ import annotations

import numpy as np

from fmocap_jax.body.skeleton import JOINT_NAMES

from ._common import FINGERS, J, face_areas, half_edges, mean_edge_lengths, mirror_points, vertex_normals
from .design import Design
from .implicit import eval_blocks, field, leaves, project
from .rigging import part_labels

TARGET_VERTICES = 11000


def _axis(lo: float, hi: float, fine: list, h_fine: float, h_coarse: float) -> np.ndarray:
    """Grid node coordinates (n,) from lo to hi: spacing h_fine inside the (a, b) intervals of `fine`,
    h_coarse elsewhere (metres)."""
    cuts = sorted({lo, hi, *[min(max(x, lo), hi) for ab in fine for x in ab]})
    nodes = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        h = h_fine if any(fa <= a and b <= fb for fa, fb in fine) else h_coarse
        n = max(1, int(np.ceil((b - a) / h)))
        nodes.append(np.linspace(a, b, n + 1)[:-1])
    return np.concatenate(nodes + [np.array([hi])])


def _grid_axes(design: Design, lo: np.ndarray, hi: np.ndarray) -> tuple:
    """Sampling axes: 3 mm (2.5 mm across the fingers, in z) around the hands, 3.5 mm on the head,
    5 mm (4 mm in z) elsewhere."""
    w = design.joints[J["left_wrist"]]
    head_lo = design.joints[J["neck"]][1] + 0.06
    x = _axis(lo[0], hi[0], [(w[0] - 0.08, hi[0]), (lo[0], -w[0] + 0.08)], 0.003, 0.005)
    y = _axis(lo[1], hi[1], [(w[1] - 0.06, w[1] + 0.05)], 0.003, 0.005)
    y_head = _axis(head_lo, hi[1], [], 0.0035, 0.0035)
    y = np.concatenate([y[y < head_lo - 0.002], y_head]) if head_lo > w[1] + 0.05 else y
    z = _axis(lo[2], hi[2], [(w[2] - 0.06, w[2] + 0.13)], 0.0025, 0.004)
    return x, y, z


def _sample_volume(tree, axes: tuple, block: int = 4) -> np.ndarray:
    """The field on the rectilinear grid axes (x (nx,), y (ny,), z (nz,)) as float32 (nx, ny, nz).

    The grid is split into block^3 node blocks; the field is evaluated at every block centre, and fully only
    in blocks whose centre lies within 1.5 block radii of the surface. Other blocks are filled with a
    same-signed lower bound of the distance."""
    grids, counts = [], []  # each axis extended to whole blocks: nb * block + 1 nodes
    for ax in axes:
        nb = -(-len(ax) // block)
        extra = nb * block + 1 - len(ax)
        grids.append(np.concatenate([ax, ax[-1] + (ax[-1] - ax[-2]) * np.arange(1, extra + 1)]))
        counts.append(nb)
    lo = np.stack(np.meshgrid(*[g[:-1:block] for g in grids], indexing="ij"), -1).reshape(-1, 3)
    hi = np.stack(np.meshgrid(*[g[block::block] for g in grids], indexing="ij"), -1).reshape(-1, 3)
    centre = ((lo + hi) / 2).astype(np.float32)
    radius = (np.linalg.norm(hi - lo, axis=1) / 2).astype(np.float32)
    coarse = field(tree, centre)
    active = np.nonzero(np.abs(coarse) < 1.5 * radius)[0]
    fill = np.sign(coarse) * np.maximum(np.abs(coarse) - radius, 1e-3)
    vol = np.repeat(fill[:, None], block ** 3, axis=1).astype(np.float32)

    nbx, nby, nbz = counts
    bi, bj, bk = np.unravel_index(active, (nbx, nby, nbz))
    r = np.arange(block)
    px = grids[0][bi[:, None] * block + r]
    py = grids[1][bj[:, None] * block + r]
    pz = grids[2][bk[:, None] * block + r]
    pts = np.stack(np.broadcast_arrays(px[:, :, None, None], py[:, None, :, None], pz[:, None, None, :]), -1)
    pts = pts.reshape(len(active), block ** 3, 3).astype(np.float32)
    sel, vals = eval_blocks(tree, pts, lo[active].astype(np.float32), hi[active].astype(np.float32))
    vals_full = np.ones((len(active), block ** 3), np.float32)
    vals_full[sel] = vals
    vol[active] = vals_full
    vol = vol.reshape(nbx, nby, nbz, block, block, block).transpose(0, 3, 1, 4, 2, 5)
    vol = vol.reshape(nbx * block, nby * block, nbz * block)
    return vol[: len(axes[0]), : len(axes[1]), : len(axes[2])]


def _vertex_neighbours(faces: np.ndarray, n: int):
    """Sparse (n, n) adjacency matrix (1 per mesh edge) of a triangle mesh."""
    import scipy.sparse as sp

    e = half_edges(faces)
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    return ((adj + adj.T) > 0).astype(np.float64)


def _is_closed_manifold(f: np.ndarray, n: int) -> bool:
    """Whether faces (F, 3) over n vertices form one closed, consistently wound genus-0 surface: every
    directed edge occurs once and its reverse once, all vertices are used, and V - E + F = 2."""
    directed = half_edges(f)
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    unique_key = np.unique(key)
    if len(unique_key) != len(key) or not np.isin(rev, unique_key).all():
        return False
    return len(np.unique(f)) == n and n - len(key) // 2 + len(f) == 2


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Signed enclosed volume (m^3) of a closed triangle mesh; positive when outward-wound."""
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


# Relative target edge length per body part (fingers = 1), for the remeshing size field.
_EDGE_SCALE = {"wrist": 1.25, "head": 1.4, "jaw": 1.3, "eye_smplhf": 1.2, "neck": 2.4, "collar": 3.2,
               "shoulder": 2.8, "elbow": 2.6, "hip": 2.9, "knee": 2.6, "ankle": 2.2, "foot": 2.0}


def _target_edge_lengths(v: np.ndarray, f: np.ndarray, design: Design, target_vertices: int) -> np.ndarray:
    """(V,) target edge length (m) per vertex: the part's relative scale (_EDGE_SCALE; 1 on the fingers,
    3.3 on the trunk) times a global length chosen so that an ideal mesh of that density has
    `target_vertices` vertices."""
    scale = [1.0 if any(x in name for x in FINGERS) else _EDGE_SCALE.get(name.split("_", 1)[-1], 3.3)
             for name in JOINT_NAMES]
    rel = np.asarray(scale)[part_labels(v, f, design)]
    area = face_areas(v, f)
    # An equilateral mesh of edge h has one vertex per 0.866 h^2 of area.
    base = np.sqrt((area / (0.866 * rel[f].mean(1) ** 2)).sum() / target_vertices)
    return base * rel


# 3-vector arithmetic on plain tuples, for the mesh editor.


def _sub(p, q):
    return (p[0] - q[0], p[1] - q[1], p[2] - q[2])


def _dot(p, q):
    return p[0] * q[0] + p[1] * q[1] + p[2] * q[2]


def _cross(p, q):
    return (p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0])


class _MeshEditor:
    """Edge split, collapse and flip on a closed, consistently wound triangle mesh (plain Python; the
    mesh is small). Faces are vertex triples in winding order; removed faces and vertices become None."""

    def __init__(self, v: np.ndarray, f: np.ndarray, h: np.ndarray):
        self.pos = [tuple(p) for p in v.tolist()]
        self.h = list(h)
        self.faces = [list(t) for t in f.tolist()]
        self.vf = [set() for _ in self.pos]  # faces around each vertex
        for fi, t in enumerate(self.faces):
            for x in t:
                self.vf[x].add(fi)

    def edges(self) -> list:
        """The current edges as sorted (a, b) pairs, a < b."""
        t = np.array([t for t in self.faces if t is not None])
        e = np.sort(half_edges(t), axis=1)
        n = len(self.pos)
        key = np.unique(e[:, 0] * n + e[:, 1])
        return list(zip((key // n).tolist(), (key % n).tolist()))

    def ratio(self, a: int, b: int) -> float:
        """Edge length over its target length."""
        d = _sub(self.pos[a], self.pos[b])
        return (_dot(d, d) ** 0.5) / ((self.h[a] + self.h[b]) / 2)

    def _wing(self, a: int, b: int):
        """(f1, f2, c, d): the faces a->b->c and b->a->d of edge a-b, or None if the edge is gone."""
        if self.pos[a] is None or self.pos[b] is None:
            return None
        shared = self.vf[a] & self.vf[b]
        if len(shared) != 2:
            return None
        f1, f2 = shared
        t = self.faces[f1]
        if t[(t.index(a) + 1) % 3] != b:
            f1, f2 = f2, f1
        c = next(x for x in self.faces[f1] if x != a and x != b)
        d = next(x for x in self.faces[f2] if x != a and x != b)
        return f1, f2, c, d

    def _normal(self, t, moved: int = -1, p=None):
        q = [p if x == moved else self.pos[x] for x in t]
        return _cross(_sub(q[1], q[0]), _sub(q[2], q[0]))

    def _set_face(self, fi: int, t: list):
        self.faces[fi] = t
        for x in t:
            self.vf[x].add(fi)

    def split(self, a: int, b: int):
        """Insert a vertex at the midpoint of edge a-b, splitting its two faces."""
        wing = self._wing(a, b)
        if wing is None:
            return
        f1, f2, c, d = wing
        m = len(self.pos)
        self.pos.append(tuple((x + y) / 2 for x, y in zip(self.pos[a], self.pos[b])))
        self.h.append((self.h[a] + self.h[b]) / 2)
        self.vf.append(set())
        self.vf[b].discard(f1)
        self.vf[a].discard(f2)
        f3, f4 = len(self.faces), len(self.faces) + 1
        self.faces += [None, None]
        self._set_face(f1, [a, m, c])
        self._set_face(f3, [m, b, c])
        self._set_face(f2, [b, m, d])
        self._set_face(f4, [m, a, d])

    def collapse(self, a: int, b: int, max_ratio: float) -> bool:
        """Merge a into b at the edge midpoint, unless that breaks the link condition, leaves an edge
        longer than max_ratio times its target, or tilts a face by more than 60 degrees."""
        wing = self._wing(a, b)
        if wing is None:
            return False
        f1, f2, c, d = wing
        na = {x for fi in self.vf[a] for x in self.faces[fi]} - {a}
        nb = {x for fi in self.vf[b] for x in self.faces[fi]} - {b}
        if na & nb != {c, d} or len(self.vf[c]) <= 3 or len(self.vf[d]) <= 3:
            return False
        p = tuple((x + y) / 2 for x, y in zip(self.pos[a], self.pos[b]))
        hm = (self.h[a] + self.h[b]) / 2
        for x in na | nb:
            dd = _sub(p, self.pos[x])
            if _dot(dd, dd) > (max_ratio * (hm + self.h[x]) / 2) ** 2:
                return False
        for fi in (self.vf[a] | self.vf[b]) - {f1, f2}:
            t = self.faces[fi]
            old, new = self._normal(t), self._normal([b if x == a else x for x in t], moved=b, p=p)
            if _dot(old, new) < 0.5 * (_dot(old, old) * _dot(new, new)) ** 0.5 or _dot(new, new) < 1e-20:
                return False
        for fi, x in ((f1, c), (f2, d)):
            self.faces[fi] = None
            for y in (a, b, x):
                self.vf[y].discard(fi)
        for fi in self.vf[a]:
            self.faces[fi] = [b if x == a else x for x in self.faces[fi]]
            self.vf[b].add(fi)
        self.vf[a], self.pos[a] = set(), None
        self.pos[b], self.h[b] = p, hm
        return True

    def flip(self, a: int, b: int) -> bool:
        """Replace edge a-b by c-d where that brings the four valences closer to 6 and the two faces are
        nearly coplanar (so the surface shape does not change)."""
        wing = self._wing(a, b)
        if wing is None:
            return False
        f1, f2, c, d = wing
        if c == d or self.vf[c] & self.vf[d]:
            return False
        va, vb, vc, vd = (len(self.vf[x]) for x in (a, b, c, d))
        if (va - 7) ** 2 + (vb - 7) ** 2 + (vc - 5) ** 2 + (vd - 5) ** 2 >= \
                (va - 6) ** 2 + (vb - 6) ** 2 + (vc - 6) ** 2 + (vd - 6) ** 2:
            return False
        n1, n2 = self._normal(self.faces[f1]), self._normal(self.faces[f2])
        m1, m2 = self._normal([a, d, c]), self._normal([d, b, c])
        l1, l2, k1, k2 = (_dot(x, x) ** 0.5 for x in (n1, n2, m1, m2))
        if min(k1, k2) < 1e-14 or _dot(n1, n2) < 0.85 * l1 * l2 or _dot(m1, m2) < 0.8 * k1 * k2:
            return False
        avg = tuple(x / l1 + y / l2 for x, y in zip(n1, n2))
        if _dot(m1, avg) < 0.8 * k1 or _dot(m2, avg) < 0.8 * k2:
            return False
        self.vf[a].discard(f2)
        self.vf[b].discard(f1)
        self._set_face(f1, [a, d, c])
        self._set_face(f2, [d, b, c])
        return True

    def arrays(self) -> tuple:
        """The current mesh as compact (V, 3) vertices and (F, 3) int64 faces."""
        alive = [i for i, p in enumerate(self.pos) if p is not None]
        index = np.full(len(self.pos), -1)
        index[alive] = np.arange(len(alive))
        f = index[np.array([t for t in self.faces if t is not None], dtype=np.int64)]
        return np.array([self.pos[i] for i in alive]), f


def _remesh_step(v: np.ndarray, f: np.ndarray, h: np.ndarray) -> tuple:
    """One round of isotropic remeshing toward target edge lengths h (V,): split edges longer than 4/3 h
    (longest first, repeatedly), collapse edges shorter than 4/5 h (shortest first), flip edges toward
    valence 6. Returns the new (vertices, faces); topology stays closed and manifold."""
    ed = _MeshEditor(v, f, h)
    for _ in range(3):
        long = sorted((r, a, b) for a, b in ed.edges() if (r := ed.ratio(a, b)) > 4 / 3)
        for _, a, b in reversed(long):
            ed.split(a, b)
        if not long:
            break
    for r, a, b in sorted((ed.ratio(a, b), a, b) for a, b in ed.edges()):
        if r >= 0.8:
            break
        if ed.pos[a] is not None and ed.pos[b] is not None and ed.ratio(a, b) < 0.8:
            ed.collapse(a, b, 4 / 3)
    for a, b in ed.edges():
        ed.flip(a, b)
    return ed.arrays()


def _relax(tree, v: np.ndarray, f: np.ndarray, iterations: int = 3, mirror=None) -> np.ndarray:
    """Tangential Laplacian relaxation of vertices (V, 3), each step re-projected onto the implicit
    surface; with `mirror` (V,) (each vertex's mirror image), kept exactly mirror-symmetric."""
    adj = _vertex_neighbours(f, len(v))
    deg = np.asarray(adj.sum(1)).ravel()
    for _ in range(iterations):
        n = vertex_normals(v, f)
        d = adj @ v / deg[:, None] - v
        d -= (d * n).sum(1, keepdims=True) * n
        v = project(tree, v + 0.5 * d, steps=1)
        if mirror is not None:
            v = (v + mirror_points(v[mirror])) / 2
    return v


def _mirror_mesh(v: np.ndarray, f: np.ndarray) -> tuple:
    """An exactly mirror-symmetric closed mesh from a closed mesh of a (nearly) symmetric surface.

    The x >= 0 half is kept: vertices within a third of an edge of the plane x = 0 are snapped onto it,
    faces crossing it are clipped there, and the half is joined to its mirror image along the cut.
    Returns vertices (V, 3), faces (F, 3) and mirror (V,): the index of each vertex's mirror image."""
    local = mean_edge_lengths(v, f)
    for snap in (0.33, 0.2, 0.1, 0.0):
        x = np.where(np.abs(v[:, 0]) < snap * local, 0.0, v[:, 0])
        pts = np.column_stack([x, v[:, 1:]])
        cut: dict = {}  # (a, b) -> index of the new vertex where edge a-b crosses the plane
        new_pts, half = [], []
        for tri in f.tolist():
            poly = []
            for k in range(3):
                a, b = tri[k], tri[(k + 1) % 3]
                if x[a] >= 0:
                    poly.append(a)
                if x[a] * x[b] < 0:
                    key = (min(a, b), max(a, b))
                    if key not in cut:
                        t = x[a] / (x[a] - x[b])
                        p = pts[a] + t * (pts[b] - pts[a])
                        p[0] = 0.0
                        cut[key] = len(pts) + len(new_pts)
                        new_pts.append(p)
                    poly.append(cut[key])
            if len(poly) >= 3 and any(x[i] > 0 for i in tri):
                half += [[poly[0], poly[i], poly[i + 1]] for i in range(1, len(poly) - 1)]
        pts = np.vstack([pts, np.reshape(new_pts, (-1, 3))])
        half = np.array(half)
        used, half = np.unique(half, return_inverse=True)
        half = half.reshape(-1, 3)
        hv = pts[used]
        on_plane = hv[:, 0] == 0.0
        copy = np.full(len(hv), -1)
        copy[~on_plane] = len(hv) + np.arange((~on_plane).sum())
        copy[on_plane] = np.flatnonzero(on_plane)
        out_v = np.vstack([hv, mirror_points(hv[~on_plane])])
        out_f = np.vstack([half, copy[half][:, ::-1]])
        mirror = np.concatenate([copy, np.flatnonzero(~on_plane)])
        if _is_closed_manifold(out_f, len(out_v)) and np.all(mirror_points(out_v[mirror]) == out_v):
            return out_v, out_f, mirror
    raise RuntimeError("could not make the mesh mirror-symmetric")


def build_mesh(design: Design, target_vertices: int = TARGET_VERTICES) -> tuple:
    """The closed, exactly mirror-symmetric surface of the design: vertices (V, 3) float64 m, faces (F, 3)
    int64 outward-wound, and mirror (V,), the index of each vertex's mirror image."""
    import fast_simplification
    from scipy.sparse.csgraph import connected_components
    from skimage import measure

    primitives = leaves(design.tree)
    lo = np.min([leaf.lo for leaf in primitives], 0) - 0.02
    hi = np.max([leaf.hi for leaf in primitives], 0) + 0.02
    axes = _grid_axes(design, lo, hi)
    vol = _sample_volume(design.tree, axes)
    idx, faces, _, _ = measure.marching_cubes(vol, 0.0, allow_degenerate=False)
    verts = np.stack([np.interp(idx[:, k], np.arange(len(axes[k])), axes[k]) for k in range(3)], 1)

    _, comp = connected_components(_vertex_neighbours(faces, len(verts)), directed=False)
    main = np.argmax(np.bincount(comp))
    faces = faces[comp[faces[:, 0]] == main]

    # Decimate below the target (the remeshing splits back up to it); the decimation rarely leaves a
    # non-manifold fin, which a slightly different count avoids.
    for extra in range(8):
        dv, df = fast_simplification.simplify(verts.astype(np.float32), faces.astype(np.int32),
                                              target_count=2 * (int(0.7 * target_vertices) - 2 - extra), agg=3)
        used, df = np.unique(df, return_inverse=True)
        f = df.reshape(-1, 3).astype(np.int64)
        if _is_closed_manifold(f, len(used)):
            break
    else:
        raise RuntimeError("mesh decimation did not give a closed manifold surface")
    v = project(design.tree, dv[used].astype(np.float64), steps=3)
    for _ in range(3):
        v, f = _remesh_step(v, f, _target_edge_lengths(v, f, design, target_vertices))
        v = _relax(design.tree, v, f, iterations=1)
    if _signed_volume(v, f) < 0:
        f = f[:, ::-1].copy()
    v, f, mirror = _mirror_mesh(v, f)
    v = _relax(design.tree, v, f, iterations=2, mirror=mirror)
    return v, f, mirror
