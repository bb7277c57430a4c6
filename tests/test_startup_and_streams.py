"""Signals during start-up, and standard streams that are closed, full or a pipe with no reader."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = {**os.environ, "PYTHONPATH": ROOT}
QUICK_RUN = ["simulate", "--preset", "plane", "--n", "3", "--duration", "0.01"]

ENTRY_POINTS = {"python -m softbody_app": [sys.executable, "-m", "softbody_app"]}
if shutil.which("softbody"):
    ENTRY_POINTS["softbody"] = [shutil.which("softbody")]


def catches(pid: int, sig: int) -> bool:
    """Whether process ``pid`` has a handler for ``sig`` (Linux /proc SigCgt mask)."""
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    except OSError:
        pass
    return False


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux /proc")
@pytest.mark.parametrize("entry", sorted(ENTRY_POINTS))
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_during_the_imports_is_one_line_and_its_exit_code(entry, sig, code):
    proc = subprocess.Popen(ENTRY_POINTS[entry] + QUICK_RUN, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)
    # the moment softbody's own first line has run: numpy, numba and the commands are not
    # imported yet (that takes far longer than this poll's millisecond)
    while not catches(proc.pid, signal.SIGTERM) and proc.poll() is None:
        time.sleep(0.001)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert err == f"softbody: interrupted by {signal.Signals(sig).name} while starting\n"
    assert out == ""


def run(argv, **kwargs):
    return subprocess.run([sys.executable, "-m", "softbody_app", *argv], env=ENV, timeout=120, **kwargs)


def test_a_pipe_whose_reader_left_is_quiet_and_the_run_still_writes_its_file(tmp_path):
    out = tmp_path / "run.npz"
    read, write = os.pipe()
    os.close(read)  # the reader has gone before the first byte: every write is EPIPE
    try:
        proc = run(QUICK_RUN + ["--json", "--output", str(out)], stdout=write, stderr=subprocess.PIPE,
                   text=True)
    finally:
        os.close(write)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    assert out.stat().st_size > 0


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_standard_output_on_a_full_device_is_one_line_and_exit_2(tmp_path):
    with open("/dev/full", "w") as full:
        proc = run(QUICK_RUN + ["--json"], stdout=full, stderr=subprocess.PIPE, text=True)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == ("softbody simulate: writing standard output (/dev/full) failed: "
                           "No space left on device; the rest of the output was dropped\n")


def test_a_closed_stdout_is_an_io_error_after_the_run(tmp_path):
    out = tmp_path / "run.npz"
    proc = run(QUICK_RUN + ["--json", "--output", str(out)], stderr=subprocess.PIPE, text=True,
               preexec_fn=lambda: os.close(1))   # >&-
    assert proc.returncode == 2 and out.stat().st_size > 0
    assert proc.stderr == ("softbody simulate: writing standard output (closed) failed: "
                           "Bad file descriptor; the rest of the output was dropped\n")


def test_a_closed_stderr_with_progress_runs_to_the_end(tmp_path):
    out = tmp_path / "run.npz"
    # 2>&- : the progress bar and any message have nowhere to go, and that is not a failure
    proc = run(QUICK_RUN + ["--progress", "--json", "--output", str(out)], stdout=subprocess.PIPE,
               text=True, preexec_fn=lambda: os.close(2))
    assert proc.returncode == 0
    assert '"steps": 10' in proc.stdout and out.stat().st_size > 0


def test_a_closed_stderr_is_not_reused_for_the_next_file(tmp_path):
    # with fd 2 closed, the next file opened would get number 2 and take every message that
    # VTK, ffmpeg or Python write to "stderr" into the user's output
    code = ("import os, sys\n"
            "from softbody_app.cli.streams import GuardedStreams\n"
            "with GuardedStreams():\n"
            f"    fd = os.open({str(tmp_path / 'out.bin')!r}, os.O_CREAT | os.O_WRONLY)\n"
            "    print('stray message', file=sys.stderr)\n"
            "    os.write(2, b'stray bytes')\n"
            "    print(fd)\n")
    proc = subprocess.run([sys.executable, "-c", code], env=ENV, stdout=subprocess.PIPE, text=True,
                          timeout=60, preexec_fn=lambda: os.close(2))
    assert proc.returncode == 0 and int(proc.stdout) > 2
    assert (tmp_path / "out.bin").read_bytes() == b""
