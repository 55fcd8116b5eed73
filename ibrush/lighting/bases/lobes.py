"""The SRBF family: ibrush's own lighting (:class:`~ibrush.lighting.model.Lighting`) as a basis.

* ``srbf``: ``count`` uniform L-SRBFs (162, 642, 2,562: the seed paper's grids) fitted to the whole map as
  ``ibrush import-env`` fits it (:func:`ibrush.lighting.envmap.fit_lighting`: band-limited, power-preserving NNLS);
* ``sharp``: ibrush's sharp-light split first (:func:`ibrush.lighting.envmap.split_sharp`: the sun and lamps kept
  as region lights at the map's own resolution), the remainder on the ``count`` lobes, as ``ibrush import-env`` does;
* ``multiscale``: the multi-scale dictionary fitted to the map (:mod:`ibrush.solver.mapfit`, which uses the
  solver's sparse solve and gives a :class:`LobeApproximation` too).

The engine renders a :class:`LobeApproximation` by its own path (``lighting``): the lobes through the T-SRBF
projection and product integrals of :class:`~ibrush.engine.transfer.TransferEngine`, the sharp lights by their
ray-cast quadrature (:mod:`ibrush.engine.sharp_radiance`); Mitsuba gets the same Lighting (its regions copied
pixel for pixel). ``project`` (the direct quadrature of the lobes) is offered for completeness.

Terms: the lobes (all of a uniform grid; the non-zero ones of a sparse fit, ``dense=False``) plus the pixels
of the sharp regions (what the lighting holds per channel); transfer stored per vertex: one number per lobe
plus one per sharp light (its radiance is a fixed function of the vertex).
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from .. import srbf
from ..envmap import fit_lighting, split_sharp
from ..model import Lighting


@dataclass
class LobeApproximation:
    """A :class:`~ibrush.lighting.model.Lighting` as an approximation (module docstring)."""

    lighting: Lighting
    basis: str
    setting: str
    #: count every lobe as a term (a uniform grid stores all of them); False: only the non-zero ones (a sparse fit)
    dense: bool = True
    transfer_resolution = None

    @property
    def coeffs(self) -> np.ndarray:
        return self.lighting.coeffs

    @property
    def sharp_pixels(self) -> int:
        return int(sum(len(s.pixels) if s.kind == "region" else 1 for s in self.lighting.sharp))

    @property
    def terms(self) -> int:
        lobes = self.lighting.n if self.dense else int(np.count_nonzero(np.any(self.lighting.coeffs != 0, axis=1)))
        return int(lobes) + self.sharp_pixels

    @property
    def transfer_floats(self) -> int:
        return int(self.lighting.n) + len(self.lighting.sharp)

    def evaluate(self, directions) -> np.ndarray:
        return self.lighting.evaluate(directions)

    def environment(self, height: int = 256):
        return self.lighting

    def project(self, samples, directions, solid_angles) -> np.ndarray:
        K = srbf.evaluate(directions, self.lighting.centres, self.lighting.bandwidths)
        return np.asarray(samples, np.float32) @ K.astype(np.float32)

    def state(self) -> dict:
        return {"kind": "lobes", "basis": self.basis, "setting": self.setting, "dense": int(self.dense),
                "lighting": json.dumps(self.lighting.to_dict(), sort_keys=True)}

    @classmethod
    def from_state(cls, st) -> "LobeApproximation":
        return cls(Lighting.from_dict(json.loads(str(np.asarray(st["lighting"])))), str(np.asarray(st["basis"])),
                   str(np.asarray(st["setting"])), bool(int(np.asarray(st.get("dense", 1)))))


@dataclass(frozen=True)
class SRBFBasis:
    """``count`` uniform L-SRBFs fitted to the whole map (module docstring)."""

    count: int
    name = "srbf"

    def fit(self, img) -> LobeApproximation:
        L, _ = fit_lighting(np.asarray(img, np.float32), int(self.count))
        L.name = f"{self.count} SRBFs"
        return LobeApproximation(L, "srbf", f"{self.count} lobes")


@dataclass(frozen=True)
class SharpSplitBasis:
    """ibrush's sharp-light split + ``count`` uniform L-SRBFs on the remainder (module docstring)."""

    count: int
    name = "sharp"

    def fit(self, img) -> LobeApproximation:
        lights, rem, _ = split_sharp(np.asarray(img, np.float32))
        L, _ = fit_lighting(rem, int(self.count))
        L.sharp = lights
        L.name = f"sharp split + {self.count} SRBFs"
        return LobeApproximation(L, "sharp", f"{self.count} lobes + {len(lights)} sharp lights")
