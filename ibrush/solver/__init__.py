"""The parts of the inverse lighting solver; :class:`ibrush.solve.Solver` is the front over them.

* :mod:`.views` -- rows of ``T'`` per camera position for the painted vertices only
  (:class:`~.views.RowView`, :class:`~.views.ViewCache`), and the full ``T'`` of the display
  (:class:`~.views.DisplayViews`);
* :mod:`.system` -- per-stroke rows (:class:`~.system.StrokeRows`) and the one normal-equation
  system per channel built from them, updated by differences (:class:`~.system.NormalSystem`);
* :mod:`.nnls` -- :func:`~.nnls.nnls_gram`, block principal pivoting on ``(H, g)``;
* :mod:`.residuals` -- :func:`~.residuals.stroke_residual`, the one residual computation, and
  :class:`~.residuals.StrokeResult`.

The objective and every modelling decision are stated in :mod:`ibrush.solve`'s docstring.
"""
