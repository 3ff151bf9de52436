import time, numpy as np, numba, sys
sys.path.insert(0, "src")
from kelvinnet.assembly.compiled import band_cholesky, _band_entry
n, kd = 760, 41
rng = np.random.default_rng(0)
A = np.zeros((n, kd + 1))
A[:, :kd] = rng.standard_normal((n, kd)) * 0.1
A[:, kd] = 10.0
for j in range(n):          # zero entries outside the matrix
    for c in range(kd):
        if j - kd + c < 0: A[j, c] = 0
def bench(f, reps=300):
    B = A.copy(); f(B, kd)
    ts = []
    for _ in range(reps):
        B = A.copy(); t0 = time.perf_counter(); f(B, kd); ts.append(time.perf_counter() - t0)
    return np.median(ts) * 1e3, min(ts) * 1e3, B
print("4-row", bench(band_cholesky)[:2])

@numba.njit(cache=False)
def flat4(B, kd):
    n = B.shape[0]
    w = kd + 1
    F = B.ravel()
    for j in range(0, n, 4):
        m = min(j + 4, n)
        for i in range(max(0, j - kd), m):
            r_lo, r_hi = max(j, i), min(m, i + kd + 1)
            if i < j and r_lo == j and r_hi == j + 4:
                r0 = j
                # row r's entry for column p is F[r*w + kd + p - r] = F[base_r + p]
                bi = i * w + kd - i
                b0 = r0 * w + kd - r0
                b1 = b0 + w - 1
                b2 = b1 + w - 1
                b3 = b2 + w - 1
                lo1 = max(r0 + 1 - kd, i - kd, 0)
                lo2 = max(r0 + 2 - kd, i - kd, 0)
                lo3 = max(r0 + 3 - kd, i - kd, 0)
                s0 = F[b0 + i]; s1 = F[b1 + i]; s2 = F[b2 + i]; s3 = F[b3 + i]
                for p in range(max(r0 - kd, i - kd, 0), lo3):
                    u = F[bi + p]
                    s0 -= u * F[b0 + p]
                    if p >= lo1:
                        s1 -= u * F[b1 + p]
                    if p >= lo2:
                        s2 -= u * F[b2 + p]
                for p in range(lo3, i):
                    u = F[bi + p]
                    s0 -= u * F[b0 + p]
                    s1 -= u * F[b1 + p]
                    s2 -= u * F[b2 + p]
                    s3 -= u * F[b3 + p]
                pivot = F[bi + i]
                F[b0 + i] = s0 / pivot
                F[b1 + i] = s1 / pivot
                F[b2 + i] = s2 / pivot
                F[b3 + i] = s3 / pivot
            else:
                for r in range(r_lo, r_hi):
                    if not _band_entry(B, kd, i, r):
                        return r + 1
    return 0

@numba.njit(cache=False, boundscheck=False)
def flat4u(B, kd):
    n = B.shape[0]
    w = kd + 1
    F = B.ravel()
    for j in range(0, n, 4):
        m = min(j + 4, n)
        for i in range(max(0, j - kd), m):
            r_lo, r_hi = max(j, i), min(m, i + kd + 1)
            if i < j and r_lo == j and r_hi == j + 4:
                r0 = j
                bi = numba.uint64(i * w + kd - i)
                b0 = numba.uint64(r0 * w + kd - r0)
                b1 = b0 + numba.uint64(w - 1)
                b2 = b1 + numba.uint64(w - 1)
                b3 = b2 + numba.uint64(w - 1)
                lo1 = max(r0 + 1 - kd, i - kd, 0)
                lo2 = max(r0 + 2 - kd, i - kd, 0)
                lo3 = max(r0 + 3 - kd, i - kd, 0)
                ii = numba.uint64(i)
                s0 = F[b0 + ii]; s1 = F[b1 + ii]; s2 = F[b2 + ii]; s3 = F[b3 + ii]
                for p in range(max(r0 - kd, i - kd, 0), lo3):
                    q = numba.uint64(p)
                    u = F[bi + q]
                    s0 -= u * F[b0 + q]
                    if p >= lo1:
                        s1 -= u * F[b1 + q]
                    if p >= lo2:
                        s2 -= u * F[b2 + q]
                for p in range(lo3, i):
                    q = numba.uint64(p)
                    u = F[bi + q]
                    s0 -= u * F[b0 + q]
                    s1 -= u * F[b1 + q]
                    s2 -= u * F[b2 + q]
                    s3 -= u * F[b3 + q]
                pivot = F[bi + ii]
                F[b0 + ii] = s0 / pivot
                F[b1 + ii] = s1 / pivot
                F[b2 + ii] = s2 / pivot
                F[b3 + ii] = s3 / pivot
            else:
                for r in range(r_lo, r_hi):
                    if not _band_entry(B, kd, i, r):
                        return r + 1
    return 0

ref = bench(band_cholesky)
for f in (flat4, flat4u):
    r = bench(f)
    print(f.__name__, r[:2], "same bits", np.array_equal(r[2], ref[2]))

@numba.njit(cache=False)
def flat8u(B, kd):
    n = B.shape[0]
    w = kd + 1
    F = B.ravel()
    U = numba.uint64
    st = U(w - 1)
    for j in range(0, n, 8):
        m = min(j + 8, n)
        for i in range(max(0, j - kd), m):
            r_lo, r_hi = max(j, i), min(m, i + kd + 1)
            if i < j and r_lo == j and r_hi == j + 8:
                r0 = j
                bi = U(i * w + kd - i)
                b0 = U(r0 * w + kd - r0)
                b1 = b0 + st; b2 = b1 + st; b3 = b2 + st
                b4 = b3 + st; b5 = b4 + st; b6 = b5 + st; b7 = b6 + st
                base = max(i - kd, 0)
                lo1 = max(r0 + 1 - kd, base); lo2 = max(r0 + 2 - kd, base)
                lo3 = max(r0 + 3 - kd, base); lo4 = max(r0 + 4 - kd, base)
                lo5 = max(r0 + 5 - kd, base); lo6 = max(r0 + 6 - kd, base)
                lo7 = max(r0 + 7 - kd, base)
                ii = U(i)
                s0 = F[b0 + ii]; s1 = F[b1 + ii]; s2 = F[b2 + ii]; s3 = F[b3 + ii]
                s4 = F[b4 + ii]; s5 = F[b5 + ii]; s6 = F[b6 + ii]; s7 = F[b7 + ii]
                for p in range(max(r0 - kd, base), lo7):
                    q = U(p)
                    u = F[bi + q]
                    s0 -= u * F[b0 + q]
                    if p >= lo1:
                        s1 -= u * F[b1 + q]
                    if p >= lo2:
                        s2 -= u * F[b2 + q]
                    if p >= lo3:
                        s3 -= u * F[b3 + q]
                    if p >= lo4:
                        s4 -= u * F[b4 + q]
                    if p >= lo5:
                        s5 -= u * F[b5 + q]
                    if p >= lo6:
                        s6 -= u * F[b6 + q]
                for p in range(lo7, i):
                    q = U(p)
                    u = F[bi + q]
                    s0 -= u * F[b0 + q]; s1 -= u * F[b1 + q]
                    s2 -= u * F[b2 + q]; s3 -= u * F[b3 + q]
                    s4 -= u * F[b4 + q]; s5 -= u * F[b5 + q]
                    s6 -= u * F[b6 + q]; s7 -= u * F[b7 + q]
                pivot = F[bi + ii]
                F[b0 + ii] = s0 / pivot; F[b1 + ii] = s1 / pivot
                F[b2 + ii] = s2 / pivot; F[b3 + ii] = s3 / pivot
                F[b4 + ii] = s4 / pivot; F[b5 + ii] = s5 / pivot
                F[b6 + ii] = s6 / pivot; F[b7 + ii] = s7 / pivot
            else:
                for r in range(r_lo, r_hi):
                    if not _band_entry(B, kd, i, r):
                        return r + 1
    return 0
r = bench(flat8u)
print("flat8u", r[:2], "same bits", np.array_equal(r[2], ref[2]))

@numba.njit(cache=False)
def entry_u(F, w, kd, i, r):
    U = numba.uint64
    br = U(r * w + kd - r); bi = U(i * w + kd - i)
    s = F[br + U(i)]
    for p in range(max(0, r - kd, i - kd), i):
        s -= F[bi + U(p)] * F[br + U(p)]
    if i < r:
        F[br + U(i)] = s / F[bi + U(i)]
        return True
    if s > 0.0:
        F[br + U(r)] = np.sqrt(s)
        return True
    return False
@numba.njit(cache=False)
def flat4ue(B, kd):
    n = B.shape[0]
    w = kd + 1
    F = B.ravel()
    for j in range(0, n, 4):
        m = min(j + 4, n)
        for i in range(max(0, j - kd), m):
            r_lo, r_hi = max(j, i), min(m, i + kd + 1)
            if i < j and r_lo == j and r_hi == j + 4:
                r0 = j
                bi = numba.uint64(i * w + kd - i)
                b0 = numba.uint64(r0 * w + kd - r0)
                b1 = b0 + numba.uint64(w - 1)
                b2 = b1 + numba.uint64(w - 1)
                b3 = b2 + numba.uint64(w - 1)
                lo1 = max(r0 + 1 - kd, i - kd, 0)
                lo2 = max(r0 + 2 - kd, i - kd, 0)
                lo3 = max(r0 + 3 - kd, i - kd, 0)
                ii = numba.uint64(i)
                s0 = F[b0 + ii]; s1 = F[b1 + ii]; s2 = F[b2 + ii]; s3 = F[b3 + ii]
                for p in range(max(r0 - kd, i - kd, 0), lo3):
                    q = numba.uint64(p)
                    u = F[bi + q]
                    s0 -= u * F[b0 + q]
                    if p >= lo1:
                        s1 -= u * F[b1 + q]
                    if p >= lo2:
                        s2 -= u * F[b2 + q]
                for p in range(lo3, i):
                    q = numba.uint64(p)
                    u = F[bi + q]
                    s0 -= u * F[b0 + q]
                    s1 -= u * F[b1 + q]
                    s2 -= u * F[b2 + q]
                    s3 -= u * F[b3 + q]
                pivot = F[bi + ii]
                F[b0 + ii] = s0 / pivot
                F[b1 + ii] = s1 / pivot
                F[b2 + ii] = s2 / pivot
                F[b3 + ii] = s3 / pivot
            else:
                for r in range(r_lo, r_hi):
                    if not entry_u(F, w, kd, i, r):
                        return r + 1
    return 0


r = bench(flat4ue)
print("flat4ue", r[:2], "same bits", np.array_equal(r[2], ref[2]))
