"""The web API's request bodies (pydantic models: types, sizes, ranges) and the size limits.

Every route of :mod:`ibrush.web.routes` takes one of these; the OpenAPI schema at
``/openapi.json`` is generated from them. Units: canvas pixels for screen positions and radii,
world units for surface points, degrees for the page camera's vertical field of view.
"""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from ..io.images import MAX_IMAGE_PIXELS  # noqa: F401  (the upload pixel budget)

MAX_JSON_BODY = 2 * 1024 * 1024
MAX_BACKGROUND_BYTES = 16 * 1024 * 1024
MAX_ENVMAP_BYTES = 64 * 1024 * 1024
MAX_WS_MESSAGE = 4096
#: an uploaded env map's pixels, checked from its header before decoding (4096 x 2048: an 8192 x 4096
#: map took 45 s and +384 MB to import on the 2-core machine; this one about a quarter)
MAX_ENVMAP_PIXELS = 4096 * 2048
#: image downloads (:mod:`ibrush.web.exportbudget`): the largest sizes accepted, the work one
#: request may cost (lobe evaluations: pixels x lobes; ~25-40 s on a 2-core machine) and how
#: long a request waits for the one export slot before a 503
MAX_EXPORT_HEIGHT = 2048  # env.exr / env.png: height (width = 2 x height)
MAX_RENDER_SIDE = 4096  # render.png: the image's long side
MAX_EXPORT_WORK = 1.5e9
EXPORT_WAIT_SECONDS = 20.0

# ----------------------------------------------------------------------------- request models
#: a valid page camera and stroke on the default scene (builtin:sphere: the unit sphere at the origin),
#: the schema's examples (and its links' bodies, :mod:`ibrush.web.openapi_links`)
EXAMPLE_CAMERA = {"origin": [0.0, 0.6, 3.6], "target": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov": 40.0,
                  "width": 64, "height": 48}
EXAMPLE_STROKE = {"brush": "diffuse", "color": {"srgb": [1.0, 0.5, 0.2]}, "radius": 8.0,
                  "points": [{"p": [0.0, 0.0, 1.0]}, {"p": [0.2, 0.1, 0.97]}], "camera": EXAMPLE_CAMERA}

Finite = Annotated[float, Field(allow_inf_nan=False, ge=-1e6, le=1e6)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Gesture = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,48}$")]
Unit = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)]


def _integral(v):
    """A JSON number without a fractional part as the integer it is: JSON Schema's ``"integer"``
    takes ``64.0`` (schemathesis sends it), so the server does too; a boolean or a string stays
    what it is and is refused."""
    return int(v) if isinstance(v, float) and v.is_integer() else v


def json_int(**bounds):
    """An integer field within ``bounds`` (``ge`` / ``lt`` / ...): what the schema's ``"type":
    "integer"`` with those bounds allows, no more (``64`` and ``64.0``). The validator comes after the
    bounds, so that they stay the schema's ``minimum`` / ``maximum``."""
    return Annotated[int, Field(**bounds), BeforeValidator(_integral)]


class Strict(BaseModel):
    """No unknown fields, and no type coercion: a boolean is not a number, a string not a number
    (what the schema says, ``"type": "number"``, is what the server takes)."""

    model_config = ConfigDict(extra="forbid", strict=True)


class CameraIn(Strict):
    """The page's camera: three.js-style vertical field of view in degrees, canvas pixels."""

    model_config = ConfigDict(json_schema_extra={"examples": [EXAMPLE_CAMERA]})

    origin: Vec3
    target: Vec3
    up: Vec3
    fov: Annotated[float, Field(allow_inf_nan=False, ge=1.0, le=170.0)]
    width: json_int(ge=8, le=8192)
    height: json_int(ge=8, le=8192)


class NewSessionIn(Strict):
    scene: Annotated[str, Field(min_length=1, max_length=512)] | None = None


class ViewIn(Strict):
    camera: CameraIn
    tag: json_int(ge=0, lt=2**32) = 0


class ToneIn(Strict):
    key: Annotated[float, Field(allow_inf_nan=False, ge=1e-4, le=100.0)] | None = None
    log_average: Annotated[float, Field(allow_inf_nan=False, ge=1e-9, le=1e9)] | None = None
    saturation: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1.0)] | None = None
    gesture: Gesture | None = None


class RoiIn(Strict):
    camera: CameraIn
    rect: Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1e5, le=1e5)]],
                    Field(min_length=4, max_length=4)]
    gesture: Gesture | None = None


class ColorIn(Strict):
    srgb: Annotated[list[Unit], Field(min_length=3, max_length=3)]
    intensity: Annotated[float, Field(allow_inf_nan=False, ge=-12.0, le=12.0)] = 0.0


class SolverIn(Strict):
    """Which solver re-solves the strokes (:data:`ibrush.solver.registry.SOLVERS`)."""

    solver: Literal["paper", "multiscale"]


class PresetIn(Strict):
    name: Literal["warm_key_cool_fill", "sky", "studio", "constant"]
    count: Literal[162, 642] = 162


class RotateIn(Strict):
    """A rotation of the lighting, relative to the lighting at the start of the gesture."""

    matrix: Annotated[list[Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1.01, le=1.01)]],
                                     Field(min_length=3, max_length=3)]], Field(min_length=3, max_length=3)]
    gesture: Gesture | None = None
    final: bool = Field(True, description="the last step of the drag: re-target the strokes")


class PointIn(Strict):
    """A surface point the page ray cast: world position, optional normal and canvas pixel."""

    p: Vec3
    n: Vec3 | None = None
    xy: Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-1e5, le=1e5)]],
                  Field(min_length=2, max_length=2)] | None = None


Points = Annotated[list[PointIn], Field(min_length=1, max_length=2000)]
StrokeId = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,40}$")]


class StrokeIn(Strict):
    model_config = ConfigDict(json_schema_extra={"examples": [EXAMPLE_STROKE]})

    brush: Literal["diffuse", "specular"]
    color: ColorIn
    radius: Annotated[float, Field(allow_inf_nan=False, ge=0.5, le=1000.0, description="brush radius, canvas pixels")]
    points: Points
    camera: CameraIn
    gesture: Gesture | None = None


class StrokePointsIn(Strict):
    points: Points
    gesture: Gesture | None = None


class StrokePatchIn(Strict):
    color: ColorIn | None = None
    enabled: bool | None = None
    brush: Literal["diffuse", "specular"] | None = None
    gesture: Gesture | None = None


class StrokeMoveIn(Strict):
    grab: Vec3
    to: Vec3
    camera: CameraIn
    gesture: Gesture | None = None


class SurfacePointIn(Strict):
    """A point inside a triangle: face index and barycentric weights of its three vertices."""

    face: json_int(ge=0, lt=2**31)
    bary: Annotated[list[Annotated[float, Field(allow_inf_nan=False, ge=-0.01, le=1.01)]],
                    Field(min_length=3, max_length=3)]


class KeyLightIn(Strict):
    """The key-light tool (issue 13): the strokes where the sun should reach and where its shadow
    should be; every other stroke feeds the smooth part (:func:`ibrush.solver.keylight.set_key_light`)."""

    lit: Annotated[list[StrokeId], Field(min_length=1, max_length=64)]
    shadow: Annotated[list[StrokeId], Field(min_length=1, max_length=64)]
    radius_deg: float = Field(0.25, allow_inf_nan=False, ge=0.05, le=20.0,
                              description="the sun disc's angular radius, degrees: where the size search "
                                          "starts, and the size kept when the strokes cannot tell sizes apart")
    fit_size: bool = Field(True, description="fit the sun's angular size to the strokes (penumbrae), "
                                             "between 0.05 and 10 degrees")


class RotateToolIn(Strict):
    grab: SurfacePointIn
    to: SurfacePointIn
    gesture: Gesture
    final: bool = Field(False, description="the last step of the drag: re-target the strokes")


MAX_STROKE_POINTS = 20000
MAX_STROKES = 500
#: the painted vertices (the solver's rows: each enabled stroke's covered vertices, summed over strokes) a
#: session's lighting is solved from. A cold solve of them must fit in the action's deadline (30 s,
#: :data:`ibrush.web.app.ACTION_SECONDS`): measured on the statue at 642 L-SRBFs (``python -m
#: validation.bounded --only solve``), 59,501 rows solve cold in 6.6 s and 120,389 in 11.1 s on a quiet
#: 2-core machine, the 500-stroke worst case (633,626 rows) in 203 s; at this limit (99,954 rows) a cold solve
#: took 11.3 s at load 2.4, within the deadline at up to about 2.5 x that. An edit that would pass it is a 400
#: naming it (:meth:`ibrush.web.state.WebSession.solve`); one that lowers the count is always allowed.
MAX_PAINTED_VERTICES = 100_000
