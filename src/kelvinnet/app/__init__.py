"""Applications on top of the library: the ``kelvinnet`` command line (:mod:`.cli`), the
paper's scenes and scene files (:mod:`.scenes`), figures (:mod:`.figures`) and parallel
sweeps (:mod:`.sweep`).  The top layer: nothing in the library imports it.
"""
