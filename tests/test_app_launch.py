"""The README's launcher (``python -m ppnn.app.launch``): warm-up, then a real Streamlit server."""

from __future__ import annotations

import json
import subprocess
import sys
import urllib.request
from pathlib import Path

from ppnn.app.serve import free_port, stop, wait_healthy

ROOT = Path(__file__).resolve().parents[1]

_PROBE = """
from ppnn.eval import _accumulate as A
from ppnn.eval import stats
before = [len(f.signatures) for f in (A._errors_block, A._bootstrap_sums, A.count_weights, stats._inverse_cdf)]
from ppnn.app.launch import warm_up
seconds = warm_up()
after = [len(f.signatures) for f in (A._errors_block, A._bootstrap_sums, A.count_weights, stats._inverse_cdf)]
import json, sys
print(json.dumps({"before": before, "after": after, "seconds": seconds, "torch": "torch" in sys.modules}))
"""


def test_warm_up_loads_the_evaluation_kernels_without_torch():
    """In a fresh interpreter: no kernel loaded before, each loaded after (the per-track pass for
    float64 and float32 predictions: the MLP's and the PPNN's), and torch not imported."""
    out = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, capture_output=True, text=True, timeout=300,
                         check=True).stdout.strip().splitlines()[-1]
    r = json.loads(out)
    assert r["before"] == [0, 0, 0, 0]
    assert r["after"][0] >= 2 and all(a >= 1 for a in r["after"][1:])  # float64 and float32 paths
    assert r["seconds"] > 0 and r["torch"] is False


def test_the_launcher_serves_the_app_after_its_warm_up(tmp_path):
    port = free_port()
    log = tmp_path / "server.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen([sys.executable, "-m", "ppnn.app.launch", "--server.port", str(port),
                                 "--server.headless", "true", "--browser.gatherUsageStats", "false"],
                                cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
        try:
            url = f"http://127.0.0.1:{port}"
            wait_healthy(url, proc, timeout_s=180.0)
            with urllib.request.urlopen(url, timeout=10) as r:
                assert r.status == 200 and b"<html" in r.read(2000).lower()
        finally:
            stop(proc)
    text = log.read_text()
    assert "PPNN Studio: server process warmed up in" in text, text[-2000:]
    assert "Traceback" not in text
