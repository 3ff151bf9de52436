"""Ctrl-C inside the embedded driver (issue 15, item 4): the compiled output loop
returns to Python every few milliseconds of work, so SIGINT one second into a long
solve raises KeyboardInterrupt at once, the SUNDIALS objects are freed on the way out,
and the next solve in the same process is bit-identical to one in a fresh process.
Run in subprocesses (a signal is the thing tested)."""

import json
import subprocess
import sys
import textwrap

SMALL = """
import hashlib
import numpy as np
import kelvinnet as kn

def small_digest():
    scene = kn.Scene(kn.lattice(12, 12), kn.Prony.paper(), kn.OnOff(0.01, 0.0, 40.0),
                     t_end=80.0)
    sol = kn.solve(scene, rtol=1e-8, t_eval=np.linspace(0.0, 80.0, 161))
    assert sol.stats["linsolver"] == "embedded"
    h = hashlib.sha256()
    for a in (sol.response, sol.displacement, sol.strain, sol.stress):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest(), sol.stats["steps"]
"""

INTERRUPTED = SMALL + """
import json, os, signal, threading, time, traceback
from kelvinnet.solvers.sundials import embedded

small_digest()  # compiles (or loads) everything first
started = threading.Event()
run_piece = embedded.EmbeddedIDA.run_piece

def marked(self, *args, **kwargs):
    started.set()
    return run_piece(self, *args, **kwargs)

embedded.EmbeddedIDA.run_piece = marked
sent = []

def interrupt():
    started.wait()
    time.sleep(1.0)  # one second into the integration
    sent.append(time.perf_counter())
    os.kill(os.getpid(), signal.SIGINT)

threading.Thread(target=interrupt, daemon=True).start()
# About 12 s uninterrupted on an idle machine (one load piece: the loop never
# returned to Python before the piece's end).
big = kn.Scene(kn.lattice(100, 100), kn.Prony.paper(), kn.Step(0.01), t_end=100.0)
try:
    kn.solve(big, rtol=1e-11)
    out = {"interrupted": False}
except KeyboardInterrupt:
    caught = time.perf_counter()
    frames = [f.name for f in traceback.extract_tb(sys.exc_info()[2])]
    out = {"interrupted": True, "delay": caught - sent[0], "in_loop": "run_piece" in frames}
embedded.EmbeddedIDA.run_piece = run_piece
out["after"] = small_digest()
print(json.dumps(out))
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
    out = _child(INTERRUPTED)
    assert out["interrupted"] and out["in_loop"]
    assert out["delay"] < 0.5, out
    assert out["after"] == _child(FRESH)["fresh"]
