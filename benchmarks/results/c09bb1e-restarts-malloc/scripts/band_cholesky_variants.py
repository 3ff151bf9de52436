import time, numpy as np, numba, sys
sys.path.insert(0, "src")
exec(open(__import__("os").path.join(__import__("os").path.dirname(__file__), "band_cholesky_bench.py")).read().split("def bench")[0])
from kelvinnet.assembly.compiled import band_cholesky
def bench(f, reps=300):
    B = A.copy(); f(B, kd)
    ts = []
    for _ in range(reps):
        B = A.copy(); t0 = time.perf_counter(); f(B, kd); ts.append(time.perf_counter() - t0)
    return np.median(ts) * 1e3, min(ts) * 1e3, B
u = numba.uint64
@numba.njit
def entry2(B, kd, i, r):
    s = B[u(r), u(kd + i - r)]
    for p in range(max(0, r - kd, i - kd), i):
        s -= B[u(i), u(kd + p - i)] * B[u(r), u(kd + p - r)]
    if i < r:
        B[u(r), u(kd + i - r)] = s / B[u(i), u(kd)]
        return True
    if s > 0.0:
        B[u(r), u(kd)] = np.sqrt(s)
        return True
    return False

@numba.njit
def plain_u(B, kd):
    n = B.shape[0]
    for j in range(0, n, 4):
        m = min(j + 4, n)
        for i in range(max(0, j - kd), m):
            r_lo, r_hi = max(j, i), min(m, i + kd + 1)
            if i < j and r_lo == j and r_hi == j + 4:
                r0, r1, r2, r3 = j, j + 1, j + 2, j + 3
                lo1 = max(r1 - kd, i - kd, 0)
                lo2 = max(r2 - kd, i - kd, 0)
                lo3 = max(r3 - kd, i - kd, 0)
                s0 = B[u(r0), u(kd + i - r0)]
                s1 = B[u(r1), u(kd + i - r1)]
                s2 = B[u(r2), u(kd + i - r2)]
                s3 = B[u(r3), u(kd + i - r3)]
                for p in range(max(r0 - kd, i - kd, 0), lo3):
                    x = B[u(i), u(kd + p - i)]
                    s0 -= x * B[u(r0), u(kd + p - r0)]
                    if p >= lo1:
                        s1 -= x * B[u(r1), u(kd + p - r1)]
                    if p >= lo2:
                        s2 -= x * B[u(r2), u(kd + p - r2)]
                for p in range(lo3, i):
                    x = B[u(i), u(kd + p - i)]
                    s0 -= x * B[u(r0), u(kd + p - r0)]
                    s1 -= x * B[u(r1), u(kd + p - r1)]
                    s2 -= x * B[u(r2), u(kd + p - r2)]
                    s3 -= x * B[u(r3), u(kd + p - r3)]
                pivot = B[u(i), u(kd)]
                B[u(r0), u(kd + i - r0)] = s0 / pivot
                B[u(r1), u(kd + i - r1)] = s1 / pivot
                B[u(r2), u(kd + i - r2)] = s2 / pivot
                B[u(r3), u(kd + i - r3)] = s3 / pivot
            else:
                for r in range(r_lo, r_hi):
                    if not entry2(B, kd, i, r):
                        return r + 1
    return 0
ref = bench(band_cholesky)
print("ref", ref[:2])
for _ in range(2):
    r = bench(plain_u); print("plain unsigned", r[:2], np.array_equal(r[2], ref[2]))
