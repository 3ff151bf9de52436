#!/bin/bash
# bare: import numpy, scipy.sparse, numba; refresh: the same plus one cached njit load
unset PYTHONDONTWRITEBYTECODE PYTHONPATH
P=/work/venv-int/bin/python
cd "$(dirname "$0")"  # beside floor_mod.py
export NUMBA_CACHE_DIR=$(mktemp -d)  # not beside the sources
$P -c "import floor_mod; floor_mod.f(1.0)"  # fill numba's cache
for i in $(seq 7); do
  b=$(nice -n 5 $P -c "import time, numpy, scipy.sparse, numba; print(round(time.process_time(), 3))")
  r=$(nice -n 5 $P -c "import time, numpy, scipy.sparse, numba, floor_mod; floor_mod.f(1.0); print(round(time.process_time(), 3))")
  echo "$b $r"
done
