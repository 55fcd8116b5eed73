"""Lighting as data: SRBF lobes, sharp lights, environment maps (radiance in linear RGB, world directions).

* :mod:`.srbf` -- Gaussian SRBFs ``G(w; xi, lam) = exp(lam (w.xi - 1))``, their integrals and bandwidth rules;
* :mod:`.model` -- :class:`~.model.Lighting` (smooth lobes + sharp lights), presets, files, map fits;
* :mod:`.sharp` -- :class:`~.sharp.SharpLight` (discs and lat-long regions);
* :mod:`.lossy` -- the loading rule of a map (lossy-compression ringing clamped, what is refused);
* :mod:`.split` -- finding a map's sharp lights (a tree of bright components);
* :mod:`.envmap` -- importing an HDR map: loading, the split, the smooth fit, mask groups;
* :mod:`.bases` -- the PRT bases a study compares (SH, Haar, free SGs, SRBFs) behind one interface.

The face keeps the names the flat ``ibrush.lighting`` module of 0.1 had.
"""
import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=['bases', 'envmap', 'lossy', 'model', 'sharp', 'split', 'srbf'],
    submod_attrs={
        'model': ['FORMAT', 'VERSION', 'READS', 'Lighting', 'fit_latlong', 'PRESETS', 'preset', 'preset_names', 'load_lighting'],
        'sharp': ['SharpLight'],
    },
)
