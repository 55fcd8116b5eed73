"""Strokes (§3.1, §3.2, §4.3): paint a new one, extend the one being painted, recolour / toggle /
change its brush, drag it along the surface, delete it. Each edit re-solves the lighting."""
from __future__ import annotations

import numpy as np
from fastapi import APIRouter

from ...core.errors import IbrushError
from ...geometry.camera import from_request as camera_from_request
from .. import painting
from ..models import MAX_STROKE_POINTS, MAX_STROKES, StrokeId, StrokeIn, StrokeMoveIn, StrokePatchIn, StrokePointsIn
from ..state import Document
from .common import AppDep, find_stroke, hdr

router = APIRouter()


@router.post("/api/sessions/{sid}/strokes", summary="Paint a new stroke (the lighting is re-solved)")
async def stroke_new(state: AppDep, sid: str, body: StrokeIn):
    cam = body.camera.model_dump()
    camera = camera_from_request(cam)

    def fn(s):
        if len(s.doc.strokes) >= MAX_STROKES:
            raise IbrushError(f"a session holds at most {MAX_STROKES} strokes", field="strokes")
        color = hdr(s, body.color)
        s.stroke_counter += 1
        sid_ = str(s.stroke_counter)
        pts = np.array([q.p for q in body.points])
        xy = [q.xy for q in body.points] if all(q.xy is not None for q in body.points) else None
        st = painting.new_stroke(s.loaded.scene, sid_, body.brush, color, body.radius, pts, camera, xy)
        warning = painting.brightness_warning(st, s.radiance())  # before the solve changes it
        s.set_camera(cam, save=False)

        def edit(doc: Document):
            doc.strokes.append(st)
            s.solve(doc)
        s.apply(f"paint {body.brush} stroke {sid_}", edit, body.gesture)
        return {"stroke": painting.stroke_public(st, s.doc.tonemap, s.results().get(st.id), s.loaded.scene),
                "solve": s.last_solve, "warning": warning}

    return await state.run(sid, fn)


@router.post("/api/sessions/{sid}/strokes/{stroke_id}/points", summary="Extend the stroke being painted")
async def stroke_points(state: AppDep, sid: str, stroke_id: StrokeId, body: StrokePointsIn):

    def fn(s):
        i = find_stroke(s.doc, stroke_id)
        old = s.doc.strokes[i]
        if len(old.points) + len(body.points) > MAX_STROKE_POINTS:
            raise IbrushError(f"a stroke holds at most {MAX_STROKE_POINTS} points; start a new one", field="points")
        pts = np.array([q.p for q in body.points])
        xy = [q.xy for q in body.points] if all(q.xy is not None for q in body.points) else None
        st = painting.extend_stroke(s.loaded.scene, old, pts, xy if old.screen is not None else None)

        def edit(doc: Document):
            doc.strokes[i] = st
            s.solve(doc)
        s.apply(f"paint stroke {stroke_id}", edit, body.gesture)
        return {"stroke": {"id": st.id, "n_vertices": st.n_vertices}, "solve": s.last_solve}

    return await state.run(sid, fn, throttle=True)


@router.patch("/api/sessions/{sid}/strokes/{stroke_id}", summary="Recolor, toggle or change the brush of a stroke")
async def stroke_patch(state: AppDep, sid: str, stroke_id: StrokeId, body: StrokePatchIn):

    def fn(s):
        i = find_stroke(s.doc, stroke_id)
        st = s.doc.strokes[i]
        labels = []
        if body.color is not None:
            st = st.recolored(hdr(s, body.color))
            labels.append("recolor")
        if body.enabled is not None:
            st = st.with_enabled(body.enabled)
            labels.append("turn on" if body.enabled else "turn off")
        if body.brush is not None:
            st = st.with_brush(body.brush)
            labels.append(f"make {body.brush}")
        if not labels:
            raise IbrushError("nothing to change (give color, enabled or brush)")

        def edit(doc: Document):
            doc.strokes[i] = st
            s.solve(doc)
        s.apply(f"{' and '.join(labels)} stroke {stroke_id}", edit, body.gesture)

    return await state.run(sid, fn)


@router.post("/api/sessions/{sid}/strokes/{stroke_id}/move", summary="Drag a stroke along the surface (§4.3)")
async def stroke_move(state: AppDep, sid: str, stroke_id: StrokeId, body: StrokeMoveIn):
    camera = camera_from_request(body.camera.model_dump())

    def fn(s):
        base = s.gesture_base(body.gesture)
        i = find_stroke(base, stroke_id)
        st = painting.move(s.loaded.scene, base.strokes[i], body.grab, body.to, camera)

        def edit(doc: Document):
            doc.strokes[find_stroke(doc, stroke_id)] = st
            s.solve(doc)
        s.apply(f"move stroke {stroke_id}", edit, body.gesture)

    return await state.run(sid, fn, throttle=True)


@router.delete("/api/sessions/{sid}/strokes/{stroke_id}", summary="Delete a stroke")
async def stroke_delete(state: AppDep, sid: str, stroke_id: StrokeId):

    def fn(s):
        i = find_stroke(s.doc, stroke_id)

        def edit(doc: Document):
            del doc.strokes[i]
            s.solve(doc)
        s.apply(f"delete stroke {stroke_id}", edit)

    return await state.run(sid, fn)
