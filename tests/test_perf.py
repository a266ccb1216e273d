"""bench/perf.py: the host stall probe sees the CPU being taken away from its thread."""

from __future__ import annotations

import sys
import threading

from bench.perf import host_stalls


def test_stall_probe_sees_a_thread_that_holds_the_cpu():
    """A second Python thread that never blocks takes the GIL for a whole switch interval
    (20 ms here) at a time: the probe must see gaps of about that length, about half the time."""
    stop = threading.Event()

    def busy():
        while not stop.is_set():
            pass

    old = sys.getswitchinterval()
    sys.setswitchinterval(0.02)
    t = threading.Thread(target=busy, daemon=True)
    t.start()
    try:
        figures = host_stalls(seconds=0.5)
    finally:
        stop.set()
        t.join()
        sys.setswitchinterval(old)
    assert figures["host_stall_max_ms"] >= 15.0
    assert figures["host_stalls_over_10ms_per_s"] >= 5.0
    assert 0.3 <= figures["host_stalled_fraction"] <= 1.0  # more where other loads share the CPU
