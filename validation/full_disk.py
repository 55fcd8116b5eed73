"""A full disk, for real (issue 27): ``ibrush serve`` with its sessions on a small tmpfs.

    sudo python -m validation.full_disk [--megabytes 3] [--scene builtin:sphere]

Mounts a tmpfs of ``--megabytes`` (needs root; without it the script says so and exits 2), puts a
1 MB filler file on it, starts the server with its sessions there and paints one stroke per request
until a save fails, then fills what is left with a second filler. Then it checks what the issue asks: the failed stroke's reply (507, saying the
change was undone), memory = disk (the strokes the server shows = the strokes in ``session.json``), no
orphan arrays file (every ``session.*.npz`` is named by ``session.json``), undo / exposure refused the
same way; a restart on the full disk (SIGTERM: how long the server took to stop) opens the session
read-only with a warning instead of never becoming ready; deleting the fillers lets saving resume.
Prints one JSON object; exits 1 when a check fails. The ENOSPC path is also tested without root
(tests/test_web_bounded.py injects the error)."""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from ibrush.geometry.camera import from_request
from ibrush.geometry.raycast import surface_points
from ibrush.geometry.scene import load_scene
from validation.web_soak import HOST, _free_port


class Serve:
    """``ibrush serve`` on ``root`` (its log outside the small disk)."""

    def __init__(self, root: Path, scene: str, log: Path):
        self.port = _free_port()
        self.url = f"http://{HOST}:{self.port}"
        self.log = open(log, "ab")
        self.proc = subprocess.Popen([sys.executable, "-m", "ibrush", "serve", scene, "--host", HOST, "--port",
                                      str(self.port), "--sessions", str(root), "--no-browser"],
                                     stdout=self.log, stderr=self.log)
        for _ in range(2400):
            try:
                if httpx.get(self.url + "/api/info", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited: see {log}")
            time.sleep(0.05)
        raise RuntimeError("the server did not start")

    def stop(self) -> float:
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return time.monotonic() - t0


def _wait_ready(http, sid, timeout=300) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = http.get(f"/api/sessions/{sid}").json()
        if st.get("ready"):
            return st
        time.sleep(0.1)
    return st


def _disk(folder: Path) -> tuple[int, list[str]]:
    """``(strokes in session.json, arrays files it does not name)``."""
    d = json.loads((folder / "session.json").read_text())
    named = {d.get("arrays"), d.get("history_arrays")}
    orphans = sorted(p.name for p in folder.glob("session.*.npz") if p.name not in named)
    return len((d.get("current") or {}).get("strokes", [])), orphans


def _points(st: dict, scene: str, n: int):
    c = from_request(st["camera"])
    rng = np.random.default_rng(1)
    uv = rng.uniform(0.42, 0.58, (n, 2))
    o, d = c.pixel_rays(uv[:, 0] * c.width, uv[:, 1] * c.height)
    p, prim, _ = surface_points(load_scene(scene), o, d)
    return p[prim >= 0]


def run(megabytes: float, scene: str, max_strokes: int = 1000) -> dict:
    mnt = Path(tempfile.mkdtemp(prefix="ibrush-full-disk-"))
    log = Path(str(mnt) + ".log")
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={int(megabytes * 1024)}k", "tmpfs",
                                            str(mnt)], capture_output=True).returncode != 0:
        print("validation.full_disk: mounting a tmpfs needs root (the ENOSPC path is tested by "
              "tests/test_web_bounded.py without it)", file=sys.stderr)
        sys.exit(2)
    out = {"megabytes": megabytes, "scene": scene}
    srv = None
    try:
        (mnt / "filler").write_bytes(b"\0" * (1 << 20))
        root = mnt / "sessions"
        srv = Serve(root, scene, log)
        http = httpx.Client(base_url=srv.url, timeout=120)
        sid = http.post("/api/sessions", json={"scene": scene}).json()["id"]
        st = _wait_ready(http, sid)
        pts = _points(st, scene, max_strokes)
        folder = root / sid
        answers = []
        for i, p in enumerate(pts):
            r = http.post(f"/api/sessions/{sid}/strokes", json={
                "brush": "diffuse", "color": {"srgb": [0.9, 0.3, 0.2]}, "radius": 10, "points": [{"p": p.tolist()}],
                "camera": st["camera"]})
            answers.append(r.status_code)
            if r.status_code != 200:
                out["failed_stroke"] = {"n": i + 1, "status": r.status_code, "error": r.json().get("error")}
                break
        shown = len(http.get(f"/api/sessions/{sid}").json()["strokes"])
        on_disk, orphans = _disk(folder)
        out.update(strokes_saved=answers.count(200), memory=shown, disk=on_disk, orphans=orphans)
        # fill what is left (a smaller save, such as an undo's, could still fit): the disk is now full for all
        fd = os.open(mnt / "filler2", os.O_WRONLY | os.O_CREAT)
        try:
            while os.write(fd, b"\0" * 4096):
                pass
        except OSError:
            pass
        finally:
            os.close(fd)
        out["after"] = {path: http.request(m, f"/api/sessions/{sid}/{path}", json=b).status_code
                        for m, path, b in [("POST", "undo", None), ("PUT", "tonemap", {"key": 0.3})]}
        out["after_equal"] = len(http.get(f"/api/sessions/{sid}").json()["strokes"]) == _disk(folder)[0]
        out["orphans_after"] = _disk(folder)[1]
        out["sigterm_seconds"] = round(srv.stop(), 2)
        srv = Serve(root, scene, log)  # a restart on the full disk
        http = httpx.Client(base_url=srv.url, timeout=120)
        t0 = time.monotonic()
        st = _wait_ready(http, sid, 120)
        out["restart"] = {"ready": bool(st.get("ready")), "seconds": round(time.monotonic() - t0, 1),
                          "saved": st.get("saved"), "strokes": len(st.get("strokes") or []),
                          "warnings": st.get("warnings")}
        out["restart"]["undo_while_full"] = http.post(f"/api/sessions/{sid}/undo").status_code
        (mnt / "filler").unlink()  # space again
        (mnt / "filler2").unlink()
        r = http.post(f"/api/sessions/{sid}/undo")
        after = http.get(f"/api/sessions/{sid}").json()
        out["space_again"] = {"undo": r.status_code, "saved": after.get("saved"), "memory": len(after["strokes"]),
                              "disk": _disk(folder)[0], "orphans": _disk(folder)[1]}
    finally:
        if srv is not None and srv.proc.poll() is None:
            srv.stop()  # a server left running would keep the mount busy
        subprocess.run(["umount", str(mnt)], capture_output=True)
    fs = out.get("failed_stroke") or {}
    out["ok"] = bool(fs.get("status") == 507 and out["memory"] == out["disk"] and not out["orphans"]
                     and out["after"] == {"undo": 507, "tonemap": 507} and out["after_equal"]
                     and not out["orphans_after"] and out["sigterm_seconds"] < 5 and out["restart"]["ready"]
                     and out["restart"]["saved"] is False and out["restart"]["undo_while_full"] == 507
                     and out["space_again"]["undo"] == 200 and out["space_again"]["saved"] is True
                     and out["space_again"]["memory"] == out["space_again"]["disk"]
                     and not out["space_again"]["orphans"])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--megabytes", type=float, default=3.0)
    ap.add_argument("--scene", default="builtin:sphere")
    a = ap.parse_args(argv)
    res = run(a.megabytes, a.scene)
    print(json.dumps(res, indent=1))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
