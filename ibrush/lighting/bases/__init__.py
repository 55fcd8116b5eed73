"""PRT bases behind one interface (:mod:`.protocol`): spherical harmonics (:mod:`.sh`), Haar wavelets on a cube
map (:mod:`.haar`), free spherical Gaussians (:mod:`.gaussians`), ibrush's SRBFs and sharp-light split
(:mod:`.lobes`); by name and from a stored state: :mod:`.catalog`. The maps as the bases see them: :mod:`.maps`."""
from .catalog import NAMES, from_state, make
from .protocol import Approximation, Basis

__all__ = ["NAMES", "from_state", "make", "Approximation", "Basis"]
