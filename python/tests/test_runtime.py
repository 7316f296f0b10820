"""The GIL is released (threads run simulations in parallel), Ctrl-C interrupts a run, and
a long series comes back without a copy. The figures print with `pytest -s`."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest

import echolock


def timed(threads, duration_s):
    ts = [
        threading.Thread(target=echolock.simulate, kwargs=dict(duration_s=duration_s, series=False))
        for _ in range(threads)
    ]
    t0 = time.perf_counter()
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    return time.perf_counter() - t0


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs two cores")
def test_two_threads_take_less_than_1_3_times_one():
    # 3000 s simulated each (3 million samples); the best of five alternating rounds of
    # each, so that another process on the machine does not decide the result.
    one, two = float("inf"), float("inf")
    for _ in range(5):
        one = min(one, timed(1, 3000.0))
        two = min(two, timed(2, 3000.0))
        if two < 1.2 * one:
            break
    load = os.getloadavg()[0]
    print(
        f"\n3000-s simulation: one thread {one:.3f} s, two threads at once {two:.3f} s "
        f"({two / one:.2f}x; load average {load:.1f} on {os.cpu_count()} cores)"
    )
    if two >= 1.3 * one and load > (os.cpu_count() or 1) - 0.5:
        pytest.skip(f"the machine is busy (load average {load:.1f}): two threads cannot get two cores")
    assert two < 1.3 * one


def test_the_gil_is_released_during_a_simulation():
    # Whatever the machine's load: while a run goes on in a thread, this thread runs Python.
    t = threading.Thread(target=echolock.simulate, kwargs=dict(duration_s=3000.0, series=False))
    count = 0
    t.start()
    while t.is_alive():
        count += 1
    assert count > 10_000


MEMORY = textwrap.dedent(
    """
    import json, echolock
    def status(key):
        for line in open("/proc/self/status"):
            if line.startswith(key):
                return int(line.split()[1]) * 1024
    fs = echolock.simulate(duration_s=1.0, series=False).config["run"]["sample_rate_hz"]
    n = 1_000_000
    open("/proc/self/clear_refs", "w").write("5")  # reset the peak (VmHWM) to now
    before = status("VmRSS:")
    sim = echolock.simulate(duration_s=n / fs)
    peak = status("VmHWM:")
    series = sim.series
    print(json.dumps({
        "samples": len(series["t_s"]),
        "series_bytes": sum(a.nbytes for a in series.values()),
        "peak_increase_bytes": peak - before,
        "owndata": any(a.flags.owndata for a in series.values()),
    }))
    """
)


@pytest.mark.skipif(not os.path.exists("/proc/self/clear_refs"), reason="needs Linux /proc")
def test_a_million_samples_come_back_without_a_copy():
    out = subprocess.run([sys.executable, "-c", MEMORY], capture_output=True, text=True, check=True)
    m = json.loads(out.stdout)
    ratio = m["peak_increase_bytes"] / m["series_bytes"]
    print(
        f"\n{m['samples']} samples: series {m['series_bytes'] / 1e6:.1f} MB, peak memory increase "
        f"{m['peak_increase_bytes'] / 1e6:.1f} MB ({ratio:.2f}x)"
    )
    assert m["samples"] == 1_000_000
    assert not m["owndata"]
    # One copy (the columns as the run fills them, handed to numpy as they are); a second
    # copy would make this at least 2.
    assert ratio < 1.3


def test_ctrl_c_interrupts_a_long_simulation():
    code = "import echolock, sys; print('running', flush=True); echolock.simulate(duration_s=1e6, series=False)"
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "running"
    time.sleep(0.5)
    t0 = time.perf_counter()
    p.send_signal(signal.SIGINT)
    try:
        _, err = p.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        p.kill()
        raise AssertionError("Ctrl-C did not stop the simulation within 20 s")
    waited = time.perf_counter() - t0
    print(f"\nCtrl-C stopped a 1e6-s simulation after {waited:.2f} s")
    assert "KeyboardInterrupt" in err
    assert p.returncode != 0
