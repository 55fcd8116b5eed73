"""The one protocol of a PRT basis: an approximation of the environment map, and the projection of the
engine's transfer onto the same functions.

A *basis* (spherical harmonics, Haar wavelets on a cube map, uniform SRBFs, free spherical Gaussians,
ibrush's sharp-light split and multi-scale dictionary) is fitted to a lat-long map and gives an
:class:`Approximation`. Precomputed radiance transfer with it is

    ``I_x = sum_j t_xj l_j``,   ``t_xj = sum_d T_x(d) dOmega_d B_j(d)``,   ``l_j`` = :attr:`Approximation.coeffs`

where ``T_x(d) dOmega_d`` are the engine's transfer samples (:meth:`ibrush.engine.transfer.TransferEngine.transfer_samples`:
BRDF x visibility x cosine x solid angle on the cube-map directions, per colour component, for one view) and
``B_j`` the basis functions. So every basis sees the same visibility samples, BRDF table, vertices and camera;
only the approximation differs. For an orthonormal basis (SH, Haar) ``sum_j t_xj l_j = sum_d T_x(d) dOmega_d
L~(d)`` with ``L~`` the approximated map: the transfer is projected exactly by the quadrature and the whole
approximation is in the lighting.

What an approximation provides (shapes: ``n`` directions or vertices, ``m`` terms, ``D`` transfer directions):

``basis``, ``setting``, ``terms``
    name (``"sh"``, ``"haar"``, ``"srbf"``, ``"sg"``, ``"sharp"``, ``"multiscale"``), its setting as text, and
    the number of lighting terms kept (the x axis of the study's curves).
``coeffs (m, 3)``
    the lighting coefficients, linear RGB radiance units of the basis.
``evaluate(dirs (n, 3)) -> (n, 3)``
    radiance of the approximated map arriving from ``dirs`` (world, +Y up).
``environment(height)``
    what Mitsuba renders as "the lighting alone": an ``(H, 2H, 3)`` float32 lat-long image (Mitsuba's
    convention, power-preserving, may hold negative radiance: SH and Haar ring) or, for the SRBF family, the
    :class:`~ibrush.lighting.model.Lighting` itself (lobes + sharp lights, which the Mitsuba export handles).
``project(samples (n, D), dirs (D, 3), solid_angles (D,)) -> (n, m)``
    the transfer's coefficients ``t_xj`` (``samples`` already include ``dOmega``).
``lighting``
    the SRBF family's :class:`~ibrush.lighting.model.Lighting` (the engine renders it by its own path: the
    T-SRBF projection and the sharp lights' ray-cast quadrature), else ``None``.
``transfer_resolution``
    the cube-map resolution the projection needs (Haar: its own ``N``), or ``None`` for any.
``transfer_floats``
    transfer numbers stored per vertex and colour component for one view (the storage measure).
``state() -> dict`` / :func:`from_state`
    plain arrays and numbers (what a study stores), and back.

:class:`Basis` is a fit: ``Basis.fit(img) -> Approximation`` for an ``(H, 2H, 3)`` lat-long map. The bases by
name, and an approximation from its state: :mod:`ibrush.lighting.bases.catalog`.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .maps import latlong_of


@runtime_checkable
class Approximation(Protocol):
    basis: str
    setting: str
    terms: int
    coeffs: np.ndarray
    transfer_resolution: int | None
    lighting: object

    def evaluate(self, directions) -> np.ndarray: ...

    def environment(self, height: int = 256): ...

    def project(self, samples, directions, solid_angles) -> np.ndarray: ...

    @property
    def transfer_floats(self) -> int: ...

    def state(self) -> dict: ...


@runtime_checkable
class Basis(Protocol):
    name: str

    def fit(self, img) -> Approximation: ...


class LinearApproximation:
    """Shared parts of the bases given by functions ``B_j``: ``evaluate = B coeffs``, ``project = samples B``.

    Subclasses set ``basis``, ``setting``, ``coeffs`` and define :meth:`functions`."""

    basis = ""
    setting = ""
    transfer_resolution = None
    lighting = None

    @property
    def terms(self) -> int:
        return int(len(self.coeffs))

    @property
    def transfer_floats(self) -> int:
        return self.terms

    def functions(self, directions) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def evaluate(self, directions) -> np.ndarray:
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        out = np.empty((len(d), 3))
        for s in range(0, len(d), 16384):
            out[s:s + 16384] = self.functions(d[s:s + 16384]) @ self.coeffs
        return out

    def environment(self, height: int = 256):
        return latlong_of(self.evaluate, height)

    def project(self, samples, directions, solid_angles) -> np.ndarray:
        return np.asarray(samples, np.float32) @ self.functions(directions).astype(np.float32)

