"""core.geometry: tet grids, marching tetrahedra, hmSDF split, region aggregation, body
completion, mesh utilities and queries (closest point, proximity, SDF).

No re-exports: importing `core.geometry.proximity` (numpy + scipy, used by `core.eval`)
must not load torch, which the tet-grid modules need.
"""
