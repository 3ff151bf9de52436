"""The SUNDIALS C API, used directly: the ctypes binding to the library that
scikit-sundae's wheel ships (:mod:`.binding`), the numba C callbacks IDA calls
(:mod:`.callbacks`) and the embedded driver that runs IDA on them (:mod:`.embedded`).
"""
