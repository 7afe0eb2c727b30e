"""Clean-up of the fused face mesh with pymeshlab (in memory: arrays in, arrays out).

Steps, each a pymeshlab filter: merge duplicate vertices; repair non-manifold edges (hole closing
needs a manifold mesh); keep the largest connected component
(``meshing_remove_connected_component_by_face_number`` with the largest component's size, found
from the edge adjacency of the triangles); close
holes of at most ``max_hole_edges`` edges; Taubin smoothing (no shrinkage, unlike Laplacian);
optional quadric edge-collapse decimation to ``target_faces``. Files are written by
``pipeline.export``.
"""

from __future__ import annotations

import logging

import numpy as np
import pymeshlab
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from recon.config import MeshConfig
from recon.fusion import FusedMesh

log = logging.getLogger(__name__)


def largest_component_faces(triangles: np.ndarray) -> int:
    """Faces in the largest connected component, triangles connected through shared edges
    (as pymeshlab's component filters count them; a shared vertex alone does not connect)."""
    if len(triangles) == 0:
        return 0
    t = np.asarray(triangles, np.int64)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, edge_id = np.unique(e, axis=0, return_inverse=True)
    f = np.tile(np.arange(len(t)), 3)
    inc = sp.csr_matrix((np.ones(len(f)), (f, edge_id.reshape(-1))))
    _, lab = connected_components(inc @ inc.T, directed=False)
    return int(np.bincount(lab).max())


def clean_mesh(mesh: FusedMesh, cfg: MeshConfig) -> FusedMesh:
    """Keep the main component, close small holes, smooth, optionally decimate."""
    if len(mesh.triangles) == 0 or not cfg.enabled:
        return mesh
    colors = mesh.colors
    if colors is not None:
        rgba = np.c_[colors, np.ones(len(colors))]
        m = pymeshlab.Mesh(mesh.vertices, mesh.triangles, v_color_matrix=rgba)
    else:
        m = pymeshlab.Mesh(mesh.vertices, mesh.triangles)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(m)
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_repair_non_manifold_edges()
    keep = largest_component_faces(ms.current_mesh().face_matrix())
    ms.meshing_remove_connected_component_by_face_number(mincomponentsize=keep, removeunref=True)
    if cfg.max_hole_edges > 0:
        try:
            ms.meshing_close_holes(maxholesize=cfg.max_hole_edges, newfaceselected=False)
        except pymeshlab.PyMeshLabException as exc:  # e.g. non-manifold vertices left
            log.warning("holes left open: pymeshlab could not close them (%s)", exc)
    if cfg.taubin_steps > 0:
        ms.apply_coord_taubin_smoothing(
            lambda_=cfg.taubin_lambda, mu=cfg.taubin_mu, stepsmoothnum=cfg.taubin_steps
        )
    if cfg.target_faces > 0 and ms.current_mesh().face_number() > cfg.target_faces:
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=cfg.target_faces, preservenormal=True, preserveboundary=True
        )
    out = ms.current_mesh()
    C = out.vertex_color_matrix()[:, :3] if colors is not None else None
    return FusedMesh(
        np.asarray(out.vertex_matrix(), np.float64), np.asarray(out.face_matrix(), np.int32), C
    )
