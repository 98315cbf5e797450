"""Ctrl-C is acted on even when the kernel hands SIGINT to a thread Python does not own."""

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import ctypes, os, signal, sys, threading, time
    import torch
    from m3l_eval.signals import check_signals

    signal.signal(signal.SIGINT, signal.default_int_handler)  # even if the test runner ignores SIGINT

    torch.set_num_threads(2)
    x = torch.randn(256, 256)
    for _ in range(3):
        x @ x  # starts torch's OpenMP worker thread
    python_threads = {t.native_id for t in threading.enumerate()}

    def blocks_sigint(tid):
        with open(f"/proc/self/task/{tid}/status") as status:
            mask = next(line for line in status if line.startswith("SigBlk")).split()[1]
        return int(mask, 16) & (1 << (signal.SIGINT - 1))

    native = [int(t) for t in os.listdir("/proc/self/task")
              if int(t) not in python_threads and not blocks_sigint(int(t))]
    if not native:
        sys.exit(3)
    SYS_tgkill = 234  # x86-64
    start = time.time()
    try:
        ctypes.CDLL(None).syscall(SYS_tgkill, os.getpid(), native[0], signal.SIGINT)
        while time.time() - start < 5:
            sum(range(1000))
            if sys.argv[1] == "check":
                check_signals()
    except KeyboardInterrupt:
        sys.exit(0)
    sys.exit(1)
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="tgkill and /proc are Linux's")
def test_a_sigint_caught_by_a_torch_worker_thread_interrupts_the_main_loop():
    import platform

    if platform.machine() != "x86_64":
        pytest.skip("the tgkill syscall number here is x86-64's")
    done = subprocess.run([sys.executable, "-c", SCRIPT, "check"], capture_output=True, text=True, timeout=120)
    if done.returncode == 3:
        pytest.skip("torch started no worker thread here")
    assert done.returncode == 0, f"SIGINT on a worker thread did not interrupt the loop: {done.stderr[-500:]}"
