"""Time integrators.  Each takes an :class:`~kelvinnet.assembly.Assembly`-backed scene
and returns a :class:`~kelvinnet.solution.Solution`; none mutates the scene."""
