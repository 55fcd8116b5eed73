"""The PRT bases by name, and an approximation back from its stored state.

A basis is named as a study file names it: ``(name, value)`` with

=============  ===========================================================  =====================================
name           value                                                        basis
=============  ===========================================================  =====================================
``sh``         order ``n`` (bands ``0 .. n-1``, ``n^2`` terms), 1-16        :class:`~.sh.SHBasis`
``haar32``     terms kept: an integer ``k`` or a fraction ``"1%"``          :class:`~.haar.HaarBasis` on 6 x 32^2
``haar64``     the same, on 6 x 64^2                                        :class:`~.haar.HaarBasis`
``srbf``       lobes of the uniform grid (162, 642, 2562, ...)              :class:`~.lobes.SRBFBasis`
``sg``         free spherical Gaussians fitted to the map                   :class:`~.gaussians.GaussianBasis`
``sharp``      lobes of the grid under ibrush's sharp-light split           :class:`~.lobes.SharpSplitBasis`
=============  ===========================================================  =====================================

``multiscale`` (ibrush's multi-scale dictionary) needs the solver's sparse solve, a layer above this one: it is
:class:`ibrush.solver.mapfit.MultiscaleBasis`, which returns a :class:`~.lobes.LobeApproximation` (so
:func:`from_state` reads it back like the other SRBF ones).
"""
from __future__ import annotations

import numpy as np

from .gaussians import GaussianApproximation, GaussianBasis
from .haar import HaarApproximation, HaarBasis
from .lobes import LobeApproximation, SharpSplitBasis, SRBFBasis
from .sh import MAX_ORDER, SHApproximation, SHBasis

#: the names :func:`make` knows, in the order a study lists them
NAMES = ("sh", "haar32", "haar64", "srbf", "sg", "sharp")

_STATES = {"sh": SHApproximation, "haar": HaarApproximation, "sg": GaussianApproximation, "lobes": LobeApproximation}


def _count(value, name) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def make(name: str, value):
    """The basis ``name`` at ``value`` (module docstring); ``ValueError`` names what is wrong."""
    if name == "sh":
        n = _count(value, name)
        if n > MAX_ORDER:
            raise ValueError(f"sh: order at most {MAX_ORDER}, got {n}")
        return SHBasis(n)
    if name in ("haar32", "haar64"):
        res = int(name[4:])
        if isinstance(value, str) and value.endswith("%"):
            try:
                f = float(value[:-1]) / 100.0
            except ValueError:
                raise ValueError(f"{name}: expected a count or a percentage like '1%', got {value!r}") from None
            if not 0 < f <= 1:
                raise ValueError(f"{name}: a percentage in (0, 100], got {value!r}")
            return HaarBasis(res, fraction=f)
        return HaarBasis(res, k=_count(value, name))
    if name == "srbf":
        return SRBFBasis(_count(value, name))
    if name == "sg":
        return GaussianBasis(_count(value, name))
    if name == "sharp":
        return SharpSplitBasis(_count(value, name))
    raise ValueError(f"unknown basis {name!r} (known: {', '.join(NAMES)}, multiscale)")


def from_state(state: dict):
    """The approximation an ``Approximation.state()`` dict describes (arrays may come back from an ``.npz``)."""
    kind = str(np.asarray(state["kind"]))
    if kind not in _STATES:
        raise ValueError(f"unknown approximation kind {kind!r}")
    return _STATES[kind].from_state(state)
