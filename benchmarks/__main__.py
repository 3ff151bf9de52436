import sys

from .harness import bench_main

sys.exit(bench_main())
