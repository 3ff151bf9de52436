"""Time integrators.  Each takes a scene (through its :class:`~kelvinnet.assembly.Assembly`)
and returns a :class:`~kelvinnet.solution.Solution`; none mutates the scene.

:mod:`.driver` owns the piece-by-piece loop, outputs, counters and the Solution; every
method plugs into it with its own integration over one load piece.
:mod:`.ida` drives SUNDIALS IDA (through scikit-sundae, or the C API directly in
:mod:`.sundials`); :mod:`.volterra` is the independent extended-trapezoid reference;
:mod:`.recursion` and :mod:`.reduced` are the peers a user would pick instead.
Imports only the model, symbolic and assembly layers (and the plain records).
"""
