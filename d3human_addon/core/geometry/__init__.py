"""core.geometry: tet grids, marching tetrahedra, hmSDF split, region aggregation, mesh tools."""

from .hmsdf import BODY, CLOTH, SplitSurface, interpolate_on_surface, split_by_hmsdf
from .marching_tets import SurfaceEdges, marching_tets
from .regions import aggregate_regions, boundary_loops, connected_components
from .tetgrid import TetGrid, build_band_grid

__all__ = [
    "BODY", "CLOTH", "SplitSurface", "SurfaceEdges", "TetGrid", "aggregate_regions",
    "boundary_loops", "build_band_grid", "connected_components", "interpolate_on_surface",
    "marching_tets", "split_by_hmsdf",
]
