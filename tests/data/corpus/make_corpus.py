"""Make the samples of tests/data/corpus/ that the current code can write (see README.md there):

* ``session_v2/``: an ``ibrush-session`` version 2 folder (the current writer);
* ``strokes_v1.json``: an ``ibrush-strokes`` version 1 file (the only stroke-file version so far);
* ``scan.obj``: builtin:sphere written as a scan comes, every third triangle wound the other way;
* ``web_v1_scan/``: the ``ibrush-web-session`` 1 page session of ``tests/data/web_session_v1`` moved onto
  ``scan.obj`` as the page saved it before mesh preparation made windings consistent (issue 23): its
  ``scene_id`` is an ``ibrush serve`` argument and its ``mesh_hash`` is that of the file's own faces,
  which the loader now re-winds (so the hash differs and the strokes are re-covered from their points);
* ``strokes_v1_scan.json``: the stroke file, likewise saved on the scan before the change.

``session_v1/`` was written by the code of b3251ee^ (the last with session version 1): see README.md.
Run from the repository root: ``python tests/data/corpus/make_corpus.py``. Each future format change
adds its sample here (and to ``tests/test_corpus.py``)."""
import json
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent.parent))

from ibrush.core.tonemap import ToneMap  # noqa: E402
from ibrush.geometry.mesh import mesh_hash  # noqa: E402
from ibrush.geometry.scene import load_scene  # noqa: E402
from ibrush.session.model import Session  # noqa: E402
from ibrush import strokes as S  # noqa: E402


def patch(sc, d, r=0.25):
    d = np.asarray(d, float) / np.linalg.norm(d)
    return np.nonzero(np.linalg.norm(sc.normals - d, axis=1) < r)[0]


def main():
    sc = load_scene("builtin:sphere")
    s = Session(sc)
    a = S.from_screen(sc, sc.camera, [[100, 90], [130, 100], [150, 120]], (0.6, 0.4, 0.3), radius=10, id="a")
    b = S.from_vertices(sc, patch(sc, (1, 0.3, 1)), (0.9, 0.9, 0.9), "specular", id="b")
    s.add_stroke(a, solve=False)
    s.add_stroke(b, solve=False)
    s.recolor("a", (0.7, 0.3, 0.2), solve=False)  # the edits of session_v1, replayed
    s.set_enabled("b", False, solve=False)
    s.set_tonemap(ToneMap(key=0.3), commit=True)
    s.set_enabled("b", True, solve=False)
    s.undo()
    out = HERE / "session_v2"
    shutil.rmtree(out, ignore_errors=True)
    s.save(out)
    S.save_strokes(HERE / "strokes_v1.json", s.strokes, sc)

    # the scan: the sphere's triangles, every third one wound the other way (the file as a scanner wrote it)
    f = np.asarray(sc.faces).copy()
    f[::3] = f[::3, ::-1]
    v = np.asarray(sc.vertices, np.float64)
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v] + [f"f {i + 1} {j + 1} {k + 1}" for i, j, k in f]
    (HERE / "scan.obj").write_text("\n".join(lines) + "\n")
    scan = load_scene(HERE / "scan.obj")
    assert np.array_equal(np.asarray(scan.vertices, np.float32), np.asarray(v, np.float32))
    old_hash = mesh_hash(scan.vertices, f, [(p.name, p.vertex_count) for p in scan.parts])
    assert old_hash != scan.mesh_hash

    src = HERE.parent / "web_session_v1" / "cD_5ITy0t9s0leaD"
    dst = HERE / "web_v1_scan" / "cD_5ITy0t9s0leaD"
    shutil.rmtree(dst.parent, ignore_errors=True)
    shutil.copytree(src, dst)
    d = json.loads((dst / "session.json").read_text())
    d["scene_id"], d["mesh_hash"] = "arg:0", old_hash
    (dst / "session.json").write_text(json.dumps(d, separators=(",", ":")))

    sd = json.loads((HERE / "strokes_v1.json").read_text())
    sd["scene"] = {"name": scan.name, "mesh_hash": old_hash, "n_vertices": scan.n_vertices, "file": "scan.obj"}
    (HERE / "strokes_v1_scan.json").write_text(json.dumps(sd))


if __name__ == "__main__":
    main()
