"""Post-processing of solutions: complex moduli from time-domain runs, cycle energies
and loop areas (:mod:`.moduli`), and the IDA-against-Volterra cross-check
(:mod:`.crosscheck`).  Sits above :func:`kelvinnet.solve`, which it calls.
"""
