"""Ctrl-C inside the embedded driver: the compiled output loop
returns to Python every few milliseconds of work, so SIGINT one second into a long
solve raises KeyboardInterrupt at once, the SUNDIALS objects are freed on the way out,
and the next solve in the same process is bit-identical to one in a fresh process.
Run in subprocesses (a signal is the thing tested)."""

import json
import signal
import subprocess
import sys
import textwrap
import time

SMALL = """
import hashlib
import numpy as np
import kelvinnet as kn

def small_digest():
    scene = kn.Scene(kn.lattice(12, 12), kn.Prony.paper(), kn.OnOff(0.01, 0.0, 40.0),
                     t_end=80.0)
    sol = kn.solve(scene, rtol=1e-8, t_eval=np.linspace(0.0, 80.0, 161))
    assert sol.stats.extra["linsolver"] == "embedded"
    h = hashlib.sha256()
    for a in (sol.response, sol.displacement, sol.strain, sol.stress):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest(), sol.stats.steps
"""

INTERRUPTED = SMALL + """
import json, signal, sys, time, traceback
# Python raises KeyboardInterrupt on SIGINT only if SIGINT was not ignored when it
# started, and a shell without job control starts its background jobs (a CI runner's,
# say) with SIGINT ignored, which children inherit: install the handler that a
# terminal's foreground process has.
signal.signal(signal.SIGINT, signal.default_int_handler)
from kelvinnet.solvers.sundials import embedded

small_digest()  # compiles (or loads) everything first
run_piece = embedded.EmbeddedIDA.run_piece

def marked(self, *args, **kwargs):
    print("integrating", flush=True)  # the parent sends SIGINT one second after this
    return run_piece(self, *args, **kwargs)

embedded.EmbeddedIDA.run_piece = marked
# One load piece, about 12 s uninterrupted on an idle machine (80 s on a loaded one).
big = kn.Scene(kn.lattice(100, 100), kn.Prony.paper(), kn.Step(0.01), t_end=100.0)
try:
    kn.solve(big, rtol=1e-11)
    out = {"interrupted": False}
except KeyboardInterrupt:
    caught = time.monotonic()
    frames = [f.name for f in traceback.extract_tb(sys.exc_info()[2])]
    out = {"interrupted": True, "caught": caught, "in_loop": "run_piece" in frames}
embedded.EmbeddedIDA.run_piece = run_piece
out["after"] = small_digest()
print(json.dumps(out), flush=True)
"""

FRESH = SMALL + """
import json
print(json.dumps({"fresh": small_digest()}))
"""


def _child(code: str) -> dict:
    r = subprocess.run([sys.executable, "-c", textwrap.dedent("import sys\n" + code)],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_ctrl_c_stops_the_embedded_driver_within_half_a_second():
    """The signal comes from outside, as a terminal's would (a thread of the child
    could not even run while compiled code held the GIL)."""
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent("import sys\n" + INTERRUPTED)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "integrating"
        time.sleep(1.0)
        sent = time.monotonic()  # CLOCK_MONOTONIC: one clock for both processes
        child.send_signal(signal.SIGINT)
        stdout, stderr = child.communicate(timeout=900)
    finally:
        child.kill()
    assert child.returncode == 0, stderr[-3000:]
    out = json.loads(stdout.strip().splitlines()[-1])
    assert out["interrupted"] and out["in_loop"], (out, stderr[-2000:])
    assert out["caught"] - sent < 0.5, out["caught"] - sent
    assert out["after"] == _child(FRESH)["fresh"]
