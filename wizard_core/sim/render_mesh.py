"""Lighter meshes for software rendering, without touching the physics.

A LIBERO frame through llvmpipe is vertex-bound: ~240k mesh triangles per camera (the Panda's
visual meshes, the pedestal, the bowl), ~97% of its cost. `simplified_render_model` returns a
copy of the MuJoCo model in which every mesh above `max_faces` triangles keeps only a
quadric-decimated subset of its faces (fast-simplification's edge collapses, vertices kept at
their original positions, normals and texture coordinates taken from the surviving vertex). The
copy only feeds `mujoco.MjrContext` (what is uploaded to the GL context); physics, collisions,
rays and `mjv_updateScene` keep using the original model, so simulation and the scripted
expert are bit-identical with or without it — only pixels change.
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import dataclass

import numpy as np


@dataclass
class SimplifyStats:
    meshes: int  # meshes decimated
    faces_before: int  # triangles over all meshes
    faces_after: int


_CACHE: dict[str, np.ndarray] = {}  # the Panda's meshes recur in every task a worker builds


def _decimate(verts: np.ndarray, faces: np.ndarray, target: int) -> np.ndarray:
    """(V, 3) float, (F, 3) int -> (F', 3) int indices into `verts`, F' ~ target."""
    key = hashlib.sha1(verts.tobytes() + faces.tobytes() + str(target).encode()).hexdigest()
    if key not in _CACHE:
        out = faces
        for _ in range(6):  # one run can stall on a mesh with many borders (the pedestal: 33k -> 5.7k)
            new = _decimate_uncached(verts, out, target)
            done = len(new) <= 1.05 * target or len(new) > 0.95 * len(out)
            out = new
            if done:
                break
        _CACHE[key] = out
    return _CACHE[key]


def _decimate_uncached(verts: np.ndarray, faces: np.ndarray, target: int) -> np.ndarray:
    import fast_simplification

    # weld vertices that share a position (MuJoCo keeps texture seams as separate vertices)
    uniq, first, weld = np.unique(verts, axis=0, return_index=True, return_inverse=True)
    wfaces = weld.reshape(-1)[faces]  # (F, 3) in welded indices
    _, _, collapses = fast_simplification.simplify(
        uniq.astype(np.float64), wfaces.astype(np.int32), target_count=int(target), return_collapses=True
    )
    rep = np.arange(len(uniq))
    rep[collapses[:, 1]] = collapses[:, 0]  # i1 collapsed into i0
    while True:  # follow chains: a survivor may itself be collapsed later
        nxt = rep[rep]
        if np.array_equal(nxt, rep):
            break
        rep = nxt
    out = rep[wfaces]  # (F, 3)
    keep = (out[:, 0] != out[:, 1]) & (out[:, 1] != out[:, 2]) & (out[:, 0] != out[:, 2])
    out = out[keep]
    _, idx = np.unique(np.sort(out, axis=1), axis=0, return_index=True)
    out = out[np.sort(idx)]
    return first[out]  # back to original vertex indices


def simplified_render_model(model, max_faces: int):
    """Copy of `model` for the render context only, with no mesh above ~`max_faces` triangles."""
    if max_faces <= 0:
        raise ValueError(f"sim.render_mesh_faces must be > 0 to simplify, got {max_faces}")
    rm = copy.copy(model)
    before = int(model.mesh_facenum.sum())
    n_done = 0
    for i in range(model.nmesh):
        nf = int(model.mesh_facenum[i])
        if nf <= max_faces:
            continue
        fa, va, nv = int(model.mesh_faceadr[i]), int(model.mesh_vertadr[i]), int(model.mesh_vertnum[i])
        faces = np.asarray(model.mesh_face[fa : fa + nf])  # (F, 3) local vertex indices
        new = _decimate(np.asarray(model.mesh_vert[va : va + nv]), faces, max_faces)
        k = len(new)
        if k == 0 or k >= nf:
            continue
        # per-corner normal / texcoord index of each vertex, from its first corner in the original
        flat = faces.reshape(-1)
        order = np.argsort(flat, kind="stable")
        vs, pos = np.unique(flat[order], return_index=True)
        corner = np.full(nv, -1, dtype=np.int64)
        corner[vs] = order[pos]  # vertex -> index of its first corner in faces.reshape(-1)
        cidx = corner[new]  # (k, 3)
        rm.mesh_face[fa : fa + k] = new
        rm.mesh_facenormal[fa : fa + k] = np.asarray(model.mesh_facenormal[fa : fa + nf]).reshape(-1)[cidx]
        if int(model.mesh_texcoordnum[i]) > 0:
            rm.mesh_facetexcoord[fa : fa + k] = np.asarray(model.mesh_facetexcoord[fa : fa + nf]).reshape(-1)[cidx]
        rm.mesh_facenum[i] = k
        n_done += 1
    return rm, SimplifyStats(n_done, before, int(rm.mesh_facenum.sum()))
