"""The model: what a scene *is*, independent of how it is solved.

Prony spectra, elastic laws (stored energies as sympy expressions), link materials
(a spectrum at a modulus with its energy), strain measures,
networks and their builders, load histories, relaxation kernels for the Volterra
reference, and the immutable, validated :class:`~kelvinnet.model.scene.Scene`.
Nothing here imports another layer of the package.
"""
