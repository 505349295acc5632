"""gaitflow.allocator: freed block memory is reused, not faulted in again."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

PROBE = r"""
import json, resource
import numpy as np
from gaitflow.allocator import tune_allocator
ok = tune_allocator()
again = tune_allocator()
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
def block_cycle():  # one block through a chain: several 3 MB outputs alive, then freed
    arrays = [np.ones(3 << 20 >> 3) for _ in range(8)]  # 16384-row skeleton-sized blocks
    del arrays
for _ in range(3):
    block_cycle()
f0 = faults()
for _ in range(10):
    block_cycle()
print(json.dumps({"ok": ok, "again": again, "faults": faults() - f0}))
"""


def _probe(env_value: str | None) -> dict:
    env = dict(os.environ)
    env.pop("GAITFLOW_MALLOC_TUNING", None)
    if env_value is not None:
        env["GAITFLOW_MALLOC_TUNING"] = env_value
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         env=env, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt (Linux)")
def test_freed_blocks_are_reused_without_page_faults():
    tuned = _probe(None)
    plain = _probe("0")
    assert tuned["ok"] and tuned["again"]
    assert not plain["ok"]
    # 10 cycles of 24 MB = 60,000 pages: untuned, glibc trims the freed heap top each time and
    # every cycle faults its memory in again
    assert plain["faults"] > 30_000
    assert tuned["faults"] < 200
