"""What broke when scikit-sundae's paths were pushed: a
solve that fails before SuperLU_MT's first factorization used to corrupt the heap at
the next solve; SUNDIALS' failure text went to stdout.  Crashes are tested in a
subprocess."""

import json
import subprocess
import sys
import textwrap

import pytest

import kelvinnet as kn
from kelvinnet.solvers.ida import LINSOLVERS


def _run(code: str, timeout: float = 600):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=timeout)


def test_twenty_failing_solves_on_every_linear_solver_then_a_normal_one():
    """rtol 1e-20 (refused up front), and the tightest tolerance accepted up front
    (rtol 1e-15, atol 1e-300), on which IDA fails at t = 0: each a clear error, never a
    crash, and the normal solve after them succeeds.  (The failure before any
    factorization, which freed garbage pointers, is now unreachable through kn.solve;
    the next test drives it through scikit-sundae directly.)"""
    r = _run(f"""
        import json, sys
        import kelvinnet as kn
        from kelvinnet.errors import SolverError
        scene = kn.Scene(kn.device(), kn.Prony.paper(), kn.Cosine(1e-3, 0.1), t_end=100.0)
        outcomes = []
        for linsolver in {list(LINSOLVERS)!r}:
            for k in range(20):
                rtol, atol = (1e-20, None) if k % 2 == 0 else (1e-15, 1e-300)
                try:
                    kn.solve(scene, rtol=rtol, atol=atol, linsolver=linsolver)
                    outcomes.append("result")
                except (ValueError, SolverError) as exc:
                    outcomes.append(type(exc).__name__ + ": " + str(exc))
        import gc; gc.collect()
        sol = kn.solve(scene, rtol=1e-6)
        print(json.dumps({{"outcomes": outcomes, "steps": sol.stats.steps}}))
    """)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert len(out["outcomes"]) == 20 * len(LINSOLVERS) and out["steps"] > 0
    refused = [o for o in out["outcomes"][::2]]
    assert all(o.startswith("ValueError: rtol=1e-20") for o in refused)
    for o in out["outcomes"][1::2]:  # a result or an error naming the time and cause
        assert o == "result" or o.startswith("SolverError: IDA failed at t=") \
            or o.startswith("ValueError: linsolver 'embedded'"), o


def test_an_unfactorized_superlu_solver_is_never_freed():
    """scikit-sundae alone on a 2-variable DAE, sparse path, failing at t = 0 with
    IDA_TOO_MUCH_ACC twenty times (the API refuses rtol 1e-20 up front): through SafeIDA the process
    lives on and a normal solve after it is right."""
    r = _run("""
        import numpy as np, scipy.sparse as sps
        from kelvinnet.solvers.sundials.sksundae import SafeIDA
        def res(t, y, yp, r):
            r[0] = yp[0] + y[0] - y[1]
            r[1] = y[1] - np.cos(t)
        opts = dict(algebraic_idx=[1], linsolver="sparse", sparsity=sps.csc_matrix(np.ones((2, 2))))
        for k in range(20):
            s = SafeIDA(res, rtol=1e-20, atol=1e-30, **opts)
            r = s.solve(np.linspace(0, 1, 3), np.array([0.0, 1.0]), np.array([1.0, 0.0]))
            assert not r.success and "too much accuracy" in r.message, r.message
            del s
        import gc; gc.collect()
        s = SafeIDA(res, rtol=1e-10, atol=1e-12, **opts)
        r = s.solve(np.linspace(0, 1, 3), np.array([0.0, 1.0]), np.array([1.0, 0.0]))
        # y0' = cos t - y0, y0(0) = 0: y0 = (cos t + sin t - exp(-t)) / 2
        exact = 0.5 * (np.cos(1.0) + np.sin(1.0) - np.exp(-1.0))
        assert r.success and abs(r.y[-1, 0] - exact) < 1e-8
        del s
        gc.collect()
        print("ok")
    """)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-3000:]


@pytest.mark.parametrize("linsolver", ["sparse", "schur"])
def test_sundials_failure_text_reaches_the_error_not_stdout(capsys, linsolver):
    scene = kn.Scene(kn.device(), kn.Prony.paper(), kn.Cosine(1e-3, 0.1), t_end=100.0)
    with pytest.raises(kn.SolverError, match=r"IDA failed at t=0.*SUNDIALS: \[IDAHandleFailure"):
        kn.solve(scene, rtol=1e-15, atol=1e-300, linsolver=linsolver)
    assert capsys.readouterr().out == ""


def test_cli_at_an_impossible_rtol_is_a_one_line_error(tmp_path):
    r = subprocess.run([sys.executable, "-c", "import sys; from kelvinnet.app.cli import main; "
                        "sys.exit(main())", "run", "moduli", "--quick", "--rtol", "1e-20",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True,
                       cwd=tmp_path, timeout=600)
    assert r.returncode == 2, r.stderr
    errors = [line for line in r.stderr.splitlines() if "error" in line]
    assert len(errors) == 1 and "rtol=1e-20" in errors[0]
    assert "Traceback" not in r.stderr and "BrokenProcessPool" not in r.stderr
