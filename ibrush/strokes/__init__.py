"""Strokes: painted colours on the surface (HDR linear RGB), their cover of the mesh, dragging, files.

One module per job: :mod:`~ibrush.strokes.record` (the :class:`Stroke` record),
:mod:`~ibrush.strokes.surface` (closest points, adjacency, geodesics of a mesh),
:mod:`~ibrush.strokes.painting` (coverage and the constructors), :mod:`~ibrush.strokes.dragging`
(moving a stroke along the surface), :mod:`~ibrush.strokes.files` (stroke files). The face keeps the
names the flat ``ibrush.strokes`` module of 0.1 had.
"""
import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=['record', 'surface', 'painting', 'dragging', 'files'],
    submod_attrs={
        'record': ['BRUSHES', 'RADIUS_UNITS', 'DEFAULT_RADIUS_PX', 'Stroke'],
        'surface': ['SurfaceIndex', 'surface_index'],
        'painting': ['MIN_WEIGHT', 'check_on_surface', 'world_radii', 'densify', 'cover', 'seen_from', 'from_screen',
                     'from_world_points', 'from_vertices', 'check_vertex_ids', 'recover', 'MAX_MOVE',
                     'recover_on_mesh', 'recovery_warning'],
        'dragging': ['move_stroke', 'nearest_edge'],
        'files': ['FORMAT', 'VERSION', 'SCHEMA_PATH', 'schema', 'validate_dict', 'strokes_to_dict', 'strokes_from_dict',
                  'load_strokes', 'save_strokes'],
    },
)
